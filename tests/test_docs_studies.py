"""The study tables of the documentation ("What the studies say", docs/studies/data/) are those the
studies would run today: the same package version, the same controllers (their settings hashes),
the same scenarios and, for the tuned studies, the same starting tunings, search spaces and budget.

The tables take minutes to remake, so they are committed; when this test fails, remake them with
the commands in ``docs/studies/data/run.json`` and then ``python -m tests.test_docs_studies``,
which rewrites that file's fingerprints.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import casadi as ca
import pytest

import mfpc_casadi
from mfpc_casadi.comparison.fingerprints import controller_hash, describe
from mfpc_casadi.reproduce import families, robustness, studies

DATA = Path(__file__).resolve().parent.parent / "docs" / "studies" / "data"

_CONTROLLERS = {"cstr": robustness.cstr_controllers, "two_tanks": robustness.tanks_controllers}
_GRIDS = {"cstr": lambda: robustness.cstr_grid()[0], "two_tanks": lambda: robustness.tanks_grid()[0]}


def _scenario_hash(scenario) -> str:
    true = scenario.true_plant
    text = repr(scenario) + json.dumps(None if true is None else true.params, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def fingerprint(name: str) -> dict:
    """What the study ``name`` runs today, on its full grid: controllers (or, tuned, the families'
    hand tunings, spaces and the budget) and scenarios, by hash."""
    plant = studies.get(name).plant_key
    if name.endswith("-tuned"):
        controllers = {k: {"hand": controller_hash(f.make(**f.hand)),
                           "space": hashlib.sha256(json.dumps(describe(f.space), sort_keys=True).encode()).hexdigest()}
                       for k, f in families.families(plant).items()}
        controllers["budget"] = robustness.FULL.budget
    else:
        controllers = {k: controller_hash(make()) for k, make in _CONTROLLERS[plant]().items()}
    return {"controllers": controllers, "scenarios": {k: _scenario_hash(sc) for k, sc in _GRIDS[plant]().items()}}


def _run() -> dict:
    return json.loads((DATA / "run.json").read_text())


def _remake(run: dict) -> str:
    return "; ".join(run["commands"])


def test_same_version():
    run = _run()
    assert run["version"] == mfpc_casadi.__version__, (
        f"the study tables were made with mfpc_casadi {run['version']}; remake them: {_remake(run)}, "
        "then `python -m tests.test_docs_studies`")


@pytest.mark.parametrize("name", _run()["studies"])
def test_same_study(name):
    run = _run()
    assert (DATA / f"{name}.csv").exists() and (DATA / f"{name}.md").exists()
    made_with = run.get("casadi")
    if made_with != ca.__version__:
        # a controller holding CasADi expressions (HEOL's flat maps) is fingerprinted by their
        # serialization, whose text changes with CasADi's version: compare in the version that made them
        pytest.skip(f"the tables' fingerprints were taken with casadi {made_with}, this is {ca.__version__}")
    assert fingerprint(name) == run["fingerprints"].get(name), (
        f"{name} would run other controllers or scenarios today than the committed tables; "
        f"remake them: {_remake(run)}, then `python -m tests.test_docs_studies`")


if __name__ == "__main__":  # rewrite the fingerprints of run.json after remaking the tables
    run = _run()
    run["fingerprints"] = {name: fingerprint(name) for name in run["studies"]}
    run["version"] = mfpc_casadi.__version__
    run["casadi"] = ca.__version__
    (DATA / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    sys.stdout.write(f"wrote {DATA / 'run.json'}\n")
