"""The studies ``mfpc-casadi reproduce`` runs, by name: the robustness studies
(:mod:`~mfpc_casadi.reproduce.robustness`) and the equal-budget ones
(:mod:`~mfpc_casadi.reproduce.equal_budget`).

Examples
--------
>>> from mfpc_casadi.reproduce import studies
>>> studies.names()
['two_tanks-robustness', 'cstr-robustness', 'two_tanks-tuned', 'cstr-tuned']
>>> studies.get("cstr-robustness").files
['cstr-robustness.csv', 'cstr-robustness.md', 'cstr-robustness.png']
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from mfpc_casadi.comparison.runner import Comparison
from mfpc_casadi.reproduce.equal_budget import (cstr_tuned_medians, run_cstr_tuned, run_two_tanks_tuned,
                                                tanks_tuned_medians)
from mfpc_casadi.reproduce.robustness import (cstr_figure, cstr_medians, run_cstr, run_two_tanks, tanks_figure,
                                              tanks_medians)


@dataclass(frozen=True)
class Study:
    """A named robustness study that ``mfpc-casadi reproduce`` runs.

    Attributes
    ----------
    name : str
        ``<plant>-robustness``.
    plant_key : str
        The plant's name.
    description : str
        One line for ``mfpc-casadi list``.
    run : callable
        ``run(size, seeds=None, **compare_kwargs) -> Comparison``.
    figure : callable
        ``figure(comparison) -> matplotlib Figure``.
    by : tuple of tuple of str
        The groupings of its summary (one table each), e.g. ``(("controller", "nabla"),)``.
    columns : tuple of str
        The metric columns of its summary.
    medians : callable, optional
        ``medians(comparison) -> str``: the Markdown table the README quotes (written first in
        ``NAME.md``, with the grid it comes from).
    full_only : bool
        Run by ``reproduce --full`` only (too long for the reduced size's few minutes).
    """

    name: str
    plant_key: str
    description: str
    run: Callable[..., Comparison]
    figure: Callable[[Comparison], object]
    by: tuple[tuple[str, ...], ...]
    columns: tuple[str, ...]
    medians: Callable[[Comparison], str] | None = None
    full_only: bool = False

    @property
    def files(self) -> list[str]:
        """The files it writes in the output folder."""
        return [f"{self.name}.csv", f"{self.name}.md", f"{self.name}.png"]

    def summary_markdown(self, cmp: Comparison) -> str:
        """The medians table (:attr:`medians`, as in the README), then one table per grouping: runs,
        diverged, failed; mean, std, median, worst of each column."""
        head = f"## medians (the README's table)\n\n{self.medians(cmp)}\n" if self.medians is not None else ""
        return head + "\n".join(f"## by {', '.join(by)}\n\n{cmp.to_markdown(by=by, columns=self.columns)}"
                                 for by in self.by)


_STUDIES = {s.name: s for s in (
    Study("two_tanks-robustness", "two_tanks",
          "two tanks, nabla -0.4..+0.4 x noise std 0..0.2 x seeds; MFPC, iP, HEOL, NMPC, LinearMPC, PI",
          run_two_tanks, tanks_figure, by=(("controller", "nabla"), ("controller", "noise")),
          columns=("h2.iae", "h2.final_abs_error"), medians=tanks_medians),
    Study("cstr-robustness", "cstr",
          "CSTR, F0 step -30..+30 % x true k0 and dH off by -20/0/+20 %; MFPC, iP, HEOL, NMPC, LinearMPC, PI",
          run_cstr, cstr_figure, by=(("controller", "F0_step"), ("controller", "k0_error", "dH_error")),
          columns=("c.iae", "h.iae", "c.max_abs_error", "h.max_abs_error", "c.final_abs_error", "h.final_abs_error"),
          medians=cstr_medians),
    Study("two_tanks-tuned", "two_tanks",
          "two_tanks-robustness's grid, every family tuned with the same budget on nabla = 0 (other seeds)",
          run_two_tanks_tuned, tanks_figure, by=(("controller", "nabla"), ("controller", "noise")),
          columns=("h2.iae", "h2.final_abs_error"), medians=tanks_tuned_medians, full_only=True),
    Study("cstr-tuned", "cstr",
          "cstr-robustness's grid, every family tuned with the same budget on the exact model",
          run_cstr_tuned, cstr_figure, by=(("controller", "F0_step"), ("controller", "k0_error", "dH_error")),
          columns=("c.iae", "h.iae", "c.max_abs_error", "h.max_abs_error", "c.final_abs_error", "h.final_abs_error"),
          medians=cstr_tuned_medians),
)}


def names() -> list[str]:
    """The registered study names."""
    return list(_STUDIES)


def get(name: str) -> Study:
    """The study called ``name``."""
    return _STUDIES[name]
