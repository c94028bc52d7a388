"""Guards that keep the public API to one vocabulary (after python-control's kwargs_test.py and
docstrings_test.py).

For every public callable of the package (the front door's ``__all__`` and every subpackage's;
functions and classes, whose constructor parameters count):

(a) every parameter is documented in the numpydoc ``Parameters`` section (for a class: its
    ``Parameters`` or ``Attributes`` section);
(b) no parameter uses a retired name for a concept the glossary names
    (:data:`mfpc_casadi.core.glossary.RETIRED`);
(c) a callable that takes ``**kwargs`` rejects an unknown keyword with a clear error (each has a
    check in ``KWARGS_CHECKS``).
"""

import inspect
import re

import pytest

import mfpc_casadi as mc
from mfpc_casadi import plants
from mfpc_casadi.core.glossary import GLOSSARY, RETIRED
from tests.public_api import public_names

#: Parameters allowed to keep a retired name, with the reason.
ALLOWED = {
    # (callable, parameter): why it keeps a retired name
    ("engine.Oscillation", "period"): "an oscillation's period, not the control period",
}


def public_callables():
    """``(qualified name, object, docstring owner)`` for every public callable of the package."""
    out = []
    for name, obj in public_names().items():
        if inspect.isclass(obj):
            if issubclass(obj, BaseException) or getattr(obj, "_is_protocol", False):
                continue  # exceptions and typing.Protocol classes take no settings
            out.append((name, obj, obj))
        elif callable(obj):
            out.append((name, obj, obj))
    return out


CALLABLES = public_callables()


def parameters(obj):
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):  # pragma: no cover - builtins
        return []
    return [p for p in sig.parameters.values() if p.name not in ("self", "cls")]


def documented_names(doc: str) -> set[str]:
    """Names listed in the docstring's Parameters / Attributes / Other Parameters sections."""
    names: set[str] = set()
    lines = (doc or "").splitlines()

    def is_header(i):
        return i + 1 < len(lines) and lines[i].strip() and set(lines[i + 1].strip()) == {"-"}

    i = 0
    while i < len(lines):
        if is_header(i) and lines[i].strip() in ("Parameters", "Attributes", "Other Parameters"):
            indent = len(lines[i]) - len(lines[i].lstrip())
            i += 2
            while i < len(lines) and not is_header(i):
                entry = lines[i]
                if entry.strip() and len(entry) - len(entry.lstrip()) == indent:
                    head = entry.strip().split(" : ")[0]
                    names.update(n.strip().lstrip("*") for n in head.split(","))
                i += 1
            continue
        i += 1
    return names


def _doc(obj) -> str:
    return inspect.getdoc(obj) or ""


@pytest.mark.parametrize("qualname,obj,owner", CALLABLES, ids=[c[0] for c in CALLABLES])
def test_every_parameter_is_documented(qualname, obj, owner):
    params = [p for p in parameters(obj) if p.kind not in (p.VAR_POSITIONAL,)]
    if not params:
        return
    doc = _doc(owner)
    if inspect.isclass(obj) and not documented_names(doc):
        doc += "\n" + _doc(obj.__init__)
    documented = documented_names(doc)
    missing = [p.name for p in params if p.name not in documented
               and not (p.kind is p.VAR_KEYWORD and re.search(rf"\*\*{p.name}\b", doc))]
    assert not missing, f"{qualname}: parameters {missing} are not in its numpydoc Parameters section"


@pytest.mark.parametrize("qualname,obj,owner", CALLABLES, ids=[c[0] for c in CALLABLES])
def test_no_parameter_uses_a_retired_name(qualname, obj, owner):
    bad = {p.name: RETIRED[p.name] for p in parameters(obj)
           if p.name in RETIRED and (qualname, p.name) not in ALLOWED}
    assert not bad, f"{qualname}: retired parameter names {bad} (old -> the glossary's name)"


def test_the_glossary_names_are_used():
    used = {p.name for _, obj, _ in CALLABLES for p in parameters(obj)}
    unused = sorted(set(GLOSSARY) - used)
    assert not unused, f"glossary terms no public callable uses: {unused}"


#: For each public callable with **kwargs: a call with an unknown keyword, which must fail clearly.
KWARGS_CHECKS = {
    "NMPC": lambda: mc.NMPC(no_such_setting=1),
    "LinearMPC": lambda: mc.LinearMPC(plants.cstr_operating_point(), no_such_setting=1),
    "IntelligentP": lambda: mc.IntelligentP([mc.IPLoop("h2", "u", alpha=5.0, gain=0.2, window=3.0)], no_such_setting=1),
    "MFPC": lambda: mc.MFPC([mc.MFPCLoop("h2", "u", alpha=5.0, horizon=5.0, window=3.0)], no_such_setting=1),
    "HEOL": lambda: mc.HEOL(mc.FlatSystem(plants.two_tanks(), ["h2"]), no_such_setting=1),
    "plants.two_tanks": lambda: plants.two_tanks(no_such_setting=1),
    "plants.van_der_pol": lambda: plants.van_der_pol(no_such_setting=1),
    "plants.cascaded_tanks_model": lambda: plants.cascaded_tanks_model(no_such_setting=1),
}


def test_every_kwargs_callable_has_a_check():
    with_kwargs = sorted(q for q, obj, _ in CALLABLES
                         if any(p.kind is p.VAR_KEYWORD for p in parameters(obj)))
    assert sorted(KWARGS_CHECKS) == with_kwargs


@pytest.mark.parametrize("name", sorted(KWARGS_CHECKS))
def test_unknown_keywords_are_rejected(name):
    with pytest.raises((TypeError, ValueError), match="no_such_setting"):
        KWARGS_CHECKS[name]()


def test_the_readme_keeps_no_copy_of_the_glossary():
    """The glossary lives in ``core/glossary.py``; the site's glossary page is generated from it at
    every build, so a copy in the README could only drift."""
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    assert "## Glossary" not in readme
    copied = [name for name, term in GLOSSARY.items() if f"| `{name}` | {term.meaning} |" in readme]
    assert not copied, f"README copies glossary entries {copied}"
