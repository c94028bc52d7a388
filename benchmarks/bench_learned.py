"""NMPC on learned tank models against NMPC on the nominal model, measured in one run.

Run: ``python benchmarks/bench_learned.py [--seeds 3]``. For each of ``two_tanks-nmpc``
(nominal model), ``two_tanks-greybox-nmpc`` and ``two_tanks-nn-nmpc`` (models learned from
2,000 samples of the true tanks, :mod:`mfpc_casadi.reproduce.experiments.learned`): the training time
and size of the model, its check RMSE, and per seed the median NMPC step time, IAE and the
worst segment-final error. Target: the neural model's median step within 3x the nominal's.
"""

from __future__ import annotations

import argparse
import statistics

import mfpc_casadi as mc
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce.experiments import learned

NAMES = {"two_tanks-nmpc": None, "two_tanks-greybox-nmpc": "greybox", "two_tanks-nn-nmpc": "nn"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    medians = {}
    for name, kind in NAMES.items():
        if kind is not None:
            model = learned.learned_model(kind)
            print(f"{kind}: {model.parameters} parameters fitted to {model.data_samples} samples in "
                  f"{model.training_s:.1f} s; check RMSE {model.check_rmse:.3f} m")
        steps, iae, finals = [], [], []
        for seed in range(args.seeds):
            res: mc.Result = experiments.run(name, seed=seed)
            m = res.metrics()
            steps.append(m.flat()["step_median_s"])
            iae.append(m.flat()["h2.iae"])
            finals.append(max(m.outputs["h2"].segment_final_abs_errors))
        medians[name] = statistics.median(steps)
        print(f"{name}: median step {medians[name] * 1e3:.2f} ms, IAE {min(iae):.1f}..{max(iae):.1f}, "
              f"worst segment-final error {max(finals):.3f}")
    ratio = medians["two_tanks-nn-nmpc"] / medians["two_tanks-nmpc"]
    print(f"neural-model NMPC step / nominal NMPC step: {ratio:.2f} (target <= 3)")


if __name__ == "__main__":
    main()
