"""The architecture, checked on the source: the layers of the subpackages, no import circles, no
import that runs back up, no private name imported across modules, a small front door."""

import importlib
from pathlib import Path

import pytest

import mfpc_casadi as mc
from tests import import_graph
from tests.public_api import LAYERS

ROOT = Path(mc.__file__).parent
EDGES = import_graph.arrows(ROOT)


def _show(arrows) -> str:
    return "\n".join(f"  {a.source}:{a.line} imports {', '.join(a.names) or a.target} from {a.target}"
                     for a in arrows)


def test_no_import_circles():
    assert import_graph.cycles(EDGES) == []


def test_no_import_runs_back_up_the_layers():
    up = import_graph.upward(EDGES)
    assert not up, f"imports from a lower layer into a higher one ({' < '.join(LAYERS)}):\n{_show(up)}"


def test_no_private_name_is_imported_across_modules():
    found = import_graph.private(EDGES)
    assert not found, f"private names imported from another module:\n{_show(found)}"


def test_the_top_level_holds_the_front_door_and_the_command_only():
    modules = sorted(p.stem for p in ROOT.glob("*.py"))
    assert set(modules) <= {"__init__", "__main__", "cli"}, modules
    packages = sorted(p.name for p in ROOT.iterdir() if (p / "__init__.py").exists())
    assert packages == sorted(LAYERS)


def test_the_front_door_is_small_and_every_name_resolves():
    assert len(mc.__all__) <= 60
    assert len(set(mc.__all__)) == len(mc.__all__)
    for name in mc.__all__:
        assert getattr(mc, name) is not None


@pytest.mark.parametrize("sub", LAYERS)
def test_every_subpackage_lists_what_it_exports(sub):
    module = importlib.import_module(f"mfpc_casadi.{sub}")
    assert module.__doc__, f"mfpc_casadi.{sub} has no docstring"
    names = getattr(module, "__all__", None)
    if sub == "reproduce":  # imported on demand: its modules build the experiments
        assert names is None
        return
    assert names and len(set(names)) == len(names)
    for name in names:
        assert hasattr(module, name), f"mfpc_casadi.{sub}.__all__ lists {name!r}, which it does not define"


def test_the_figures_of_the_graph_add_up():
    figures = import_graph.figures(ROOT)
    assert figures["layers"] == len(LAYERS)
    assert figures["cycles"] == 0 and figures["upward imports"] == 0
    assert figures["import arrows"] == len({(a.source, a.target) for a in EDGES}) > 100


def test_the_checks_catch_what_they_look_for(tmp_path):
    """The graph functions on a toy package with a circle, an upward and a private import."""
    pkg = tmp_path / "mfpc_casadi"
    for sub in ("core", "engine"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "core" / "a.py").write_text("from mfpc_casadi.engine.b import run\n")
    (pkg / "engine" / "b.py").write_text("def run():\n    from ..core.a import _helper\n")
    edges = import_graph.arrows(pkg)
    assert import_graph.cycles(edges) == [["mfpc_casadi.core.a", "mfpc_casadi.engine.b"]]
    assert [(a.source, a.target) for a in import_graph.upward(edges)] == [("mfpc_casadi.core.a",
                                                                            "mfpc_casadi.engine.b")]
    assert [a.names for a in import_graph.private(edges)] == [("_helper",)]


def test_one_naming_pattern_for_errors_and_warnings():
    """Every public exception is a ``<Thing>Error``, every warning a ``<Thing>Warning``."""
    from tests.public_api import public_names
    wrong = []
    for qualname, obj in public_names().items():
        if isinstance(obj, type) and issubclass(obj, Warning):
            wrong += [qualname] if not obj.__name__.endswith("Warning") else []
        elif isinstance(obj, type) and issubclass(obj, BaseException):
            wrong += [qualname] if not obj.__name__.endswith("Error") else []
    assert wrong == []


def test_no_history_in_the_package_source():
    """Names and docstrings say what a thing is, not which issue or version brought it."""
    import re
    pattern = re.compile(r"\b[Ii]ssue \d+|\bmfpc2\.py|\bv?0\.[12](\.0)?'s\b")
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in ROOT.rglob("*.py")
             for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert found == [], "\n".join(found)
