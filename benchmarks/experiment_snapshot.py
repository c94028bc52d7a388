"""Refactor check: save every experiment's states, inputs and metrics, or compare two saves.

Run: ``python benchmarks/experiment_snapshot.py save DIR`` (seed 0, every registered
experiment), then after a change ``python benchmarks/experiment_snapshot.py compare OLD NEW``:
per experiment the largest |dx|, |du| and the metrics that differ by more than 1e-9
(relative to max(1, |value|)), timing aside. Experiments are matched by name; ``--rename
old=new`` maps renamed ones (e.g. ``--rename tanks-=two_tanks-``).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np


def flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def save(directory: Path) -> None:
    from mfpc_casadi.reproduce import experiments
    directory.mkdir(parents=True, exist_ok=True)
    for name in experiments.names():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = experiments.get(name).run(seed=0)
        np.savez(directory / f"{name}.npz", x=res.x, u=res.u)
        (directory / f"{name}.json").write_text(json.dumps(res.metrics().to_dict(), indent=1))
        print(name, res.status, flush=True)


def differences(m0: dict, m1: dict) -> list:
    diffs = []
    for k, v0 in m0.items():
        if k.startswith("timing") or k == "experiment":
            continue
        v1 = m1.get(k, "MISSING")
        if isinstance(v0, float) and isinstance(v1, float):
            if abs(v0 - v1) > 1e-9 * max(1.0, abs(v0)):
                diffs.append((k, v0, v1))
        elif v0 != v1:
            diffs.append((k, v0, v1))
    return diffs


def compare(old: Path, new: Path, renames: list[tuple[str, str]]) -> int:
    bad = 0
    for f in sorted(old.glob("*.json")):
        name = f.stem
        target = name
        for a, b in renames:
            target = target.replace(a, b, 1) if target.startswith(a) else target
        if not (new / f"{target}.json").exists():
            print(f"{name}: no {target} in {new}")
            bad += 1
            continue
        z0, z1 = np.load(old / f"{name}.npz"), np.load(new / f"{target}.npz")
        dx = float(np.nanmax(np.abs(z0["x"] - z1["x"]))) if z0["x"].shape == z1["x"].shape else np.inf
        du = float(np.nanmax(np.abs(z0["u"] - z1["u"]))) if z0["u"].shape == z1["u"].shape else np.inf
        diffs = differences(flat(json.loads(f.read_text())), flat(json.loads((new / f"{target}.json").read_text())))
        bad += bool(diffs) or dx > 1e-9 or du > 1e-9
        print(f"{name} -> {target}: max |dx| {dx:.2g}, max |du| {du:.2g}, metrics that differ: {diffs}")
    return bad


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("save")
    s.add_argument("directory", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--rename", action="append", default=[], help="old_prefix=new_prefix")
    args = parser.parse_args()
    if args.command == "save":
        save(args.directory)
        return 0
    return 1 if compare(args.old, args.new, [tuple(r.split("=", 1)) for r in args.rename]) else 0


if __name__ == "__main__":
    raise SystemExit(main())
