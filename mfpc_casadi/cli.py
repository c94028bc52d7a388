"""The ``mfpc-casadi`` command: list, run, reproduce and compare the named experiments."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import experiments
from .summary import markdown_table, summary_rows, write_summary


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line and exit code 2, no usage dump
        self.exit(2, f"mfpc-casadi: error: {message} (see mfpc-casadi --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mfpc-casadi", description="Model-free predictive control, HEOL and MPC experiments.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the experiment names")
    run = sub.add_parser("run", help="run one experiment, write its figure and metrics")
    run.add_argument("name")
    run.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
    run.add_argument("--json", action="store_true", help="print the metrics JSON on stdout")
    run.add_argument("--seed", type=int, default=0, help="measurement-noise seed (default 0)")
    rep = sub.add_parser("reproduce", help="run every experiment: figures and comparison tables")
    rep.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
    cmp_ = sub.add_parser("compare", help="all controllers on one plant's scenario, one table")
    cmp_.add_argument("plant", help="plant key, e.g. cstr or tanks")
    cmp_.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
    cmp_.add_argument("--seed", type=int, default=0)
    return parser


def _save_run(exp, result, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig = exp.figure(result)
    fig.savefig(out / f"{exp.name}.png", dpi=110)
    plt.close(fig)
    (out / f"{exp.name}.json").write_text(json.dumps(result.metrics(), indent=2))


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 for bad names or options)."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "list":
            for name in experiments.names():
                print(f"{name:28s} {experiments.get(name).description}")
            return 0
        if args.command == "run":
            exp = experiments.get(args.name)
            result = exp.run(seed=args.seed)
            _save_run(exp, result, args.out)
            if args.json:
                print(json.dumps(result.metrics(), indent=2))
            else:
                print(f"{exp.name}: {result.status}; wrote {args.out / (exp.name + '.png')} and .json")
            return 0
        if args.command == "compare":
            exps = experiments.for_plant(args.plant)
            rows = summary_rows([e.run(seed=args.seed) for e in exps])
            write_summary(rows, args.out, stem=f"compare-{args.plant}")
            print(markdown_table(rows))
            return 0
        if args.command == "reproduce":
            results = []
            for name in experiments.names():
                exp = experiments.get(name)
                result = exp.run()
                _save_run(exp, result, args.out)
                results.append(result)
                print(f"{name}: {result.status}", flush=True)
            rows = summary_rows(results)
            csv_path, md_path = write_summary(rows, args.out)
            for plant in sorted({experiments.get(r.experiment_name).plant for r in results}):
                plant_rows = [row for row, r in zip(rows, results)
                              if experiments.get(r.experiment_name).plant == plant
                              and experiments.get(r.experiment_name).in_comparison]
                write_summary(plant_rows, args.out, stem=f"compare-{plant}")
            print(f"wrote {csv_path} and {md_path}")
            return 0
    except experiments.UnknownExperimentError as err:
        print(f"mfpc-casadi: error: {err}", file=sys.stderr)
        return 2
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
