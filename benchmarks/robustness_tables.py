"""The README's robustness tables: any study at the full grids with fewer noise seeds, resumable.

Run: ``python benchmarks/robustness_tables.py cstr-robustness cstr-tuned --seeds 1 --workers 2``
(any names of ``mfpc-casadi list``'s studies; default all four). Each study runs on its full grid
(:data:`mfpc_casadi.reproduce.robustness.FULL`: the ``nabla`` x noise and F0-step x k0 x dH grids, the tuned
studies' 40 trials per family) with ``--seeds`` noise seeds instead of the full size's 20
(``--budget`` changes the trials), every finished run stored in ``--store`` (a rerun after Ctrl-C
runs only what is missing), and writes ``NAME.md`` (the medians and the summaries, as
``reproduce`` does) and ``NAME.csv`` in ``--out``. ``mfpc-casadi reproduce --full`` is the same at
20 seeds, which takes hours on two cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from mfpc_casadi.core.files import atomic_write_text
from mfpc_casadi.reproduce import robustness, studies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=studies.names())
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--budget", type=int, default=robustness.FULL.budget)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--store", default="robustness-runs")
    parser.add_argument("--out", default="robustness-tables")
    args = parser.parse_args()
    size = dataclasses.replace(robustness.FULL, seeds=args.seeds, budget=args.budget)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(args.workers) as executor:
        for name in args.names:
            study = studies.get(name)
            started = time.perf_counter()
            cmp = study.run(size, executor=executor, store=Path(args.store) / name, progress=True)
            heading = (f"{name}: full grid, {args.seeds} noise seed(s), budget {args.budget}, {len(cmp.table)} runs; "
                       f"`python benchmarks/robustness_tables.py {name} --seeds {args.seeds} --budget {args.budget}`")
            atomic_write_text(out / f"{name}.md", f"{heading}\n\n{study.summary_markdown(cmp)}")
            atomic_write_text(out / f"{name}.csv", cmp.table.to_csv(index=False))
            print(f"{name}: {len(cmp.table)} runs in {time.perf_counter() - started:.0f} s -> {out / name}.md",
                  flush=True)


if __name__ == "__main__":
    main()
