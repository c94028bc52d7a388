"""The paper's figure layouts, shared by the experiments of each plant."""

from __future__ import annotations

from ..plotting import Line, Panel, measured, reference


def cstr_panels(result, nominal: dict[str, str] | None = None, references: dict[str, str] | None = None):
    """Tc, F (with nominal controls if given); c, T, h with their set-points or references.

    ``nominal`` maps an input to the signal holding its nominal value (HEOL's u*);
    ``references`` maps an output to a reference-trajectory signal (default: the set-point).
    """
    nominal = nominal or {}
    references = references or {}

    def input_panel(u):
        lines = [Line(u, u, "-", "tab:blue")]
        if u in nominal:
            lines.append(reference(nominal[u], "nominal control"))
        return Panel(f"{u} ({result.units.get(u, '')})", tuple(lines))

    def output_panel(y):
        ref = references.get(y, f"{y}_sp")
        label = "reference trajectory" if y in references else "set-point"
        return Panel(f"{y} ({result.units.get(y, '')})", (measured(y), reference(ref, label)))

    return [input_panel("Tc"), input_panel("F"), output_panel("c"),
            Panel(f"T ({result.units.get('T', '')})", (measured("T"),)), output_panel("h")]


def tanks_panels(result, nominal_input: str | None = None, reference_output: str | None = None):
    """u (with u* if given); set-point or reference y* and y; the levels h1 and h2."""
    u_lines = [Line("u", "u", "-", "tab:blue")]
    if nominal_input:
        u_lines.append(reference(nominal_input, "u*"))
    y_ref = reference(reference_output, "y*") if reference_output else reference("h2_sp", "set-point")
    return [
        Panel("u", tuple(u_lines)),
        Panel("y = h2", (Line("h2", "y", "-", "black"), y_ref)),
        Panel("tank levels", (Line("h1", "h1", "-", "tab:blue"), Line("h2", "h2", "-", "tab:orange"))),
    ]
