"""The ``mfpc-casadi`` command: list, run, reproduce and compare the named experiments.

Errors are one line on stderr: ``mfpc-casadi: error: ...`` with exit code 2 for bad names or
options (an unwritable ``--out`` is found before anything is computed), ``mfpc-casadi:
interrupted`` with exit code 130 on Ctrl-C. Output closed early (``... --json | head -n 1``) ends
the command quietly with exit code 1. Every file is written atomically (:mod:`mfpc_casadi.files`).

``reproduce`` keeps ``manifest.json`` in its output folder: what ran, the status and the files of
each experiment, start and end times (UTC), seed and versions, and ``"complete"``. It is rewritten
after every experiment, and ``complete`` becomes true only when every experiment succeeded and all
tables were written. A new ``reproduce`` first deletes the files the previous manifest lists (and
no others), so old results never stay next to a new summary. An experiment that raises is recorded
as ``"failed"`` with its error, reported in one line, and the others still run (exit code 1).
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from . import experiments
from .files import atomic_path, atomic_write_text
from .summary import markdown_table, summary_rows, write_summary

MANIFEST = "manifest.json"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line and exit code 2, no usage dump
        self.exit(2, f"mfpc-casadi: error: {message} (see mfpc-casadi --help)\n")


class UsageError(Exception):
    """A bad option value found after parsing: one line on stderr, exit code 2."""


def _seed(text: str) -> int:
    """``--seed``: an integer ``numpy.random.default_rng`` accepts (non-negative)."""
    try:
        value = int(text)
        np.random.default_rng(value)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(
            f"invalid seed {text!r}: a seed is a non-negative integer, e.g. --seed 0") from None
    return value


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mfpc-casadi", description="Model-free predictive control, HEOL and MPC experiments.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the experiment names")
    run = sub.add_parser("run", help="run one experiment, write its figure and metrics")
    run.add_argument("name")
    run.add_argument("--json", action="store_true", help="print the metrics JSON on stdout")
    rep = sub.add_parser("reproduce", help="run every experiment: figures, comparison tables, manifest.json")
    cmp_ = sub.add_parser("compare", help="all controllers on one plant's scenario, one table")
    cmp_.add_argument("plant", help="plant name, e.g. cstr or two_tanks")
    for command in (run, rep, cmp_):
        command.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
        command.add_argument("--seed", type=_seed, default=0, help="measurement-noise seed (default 0)")
    return parser


def _writable_out(out: Path) -> Path:
    """Create ``out`` (parents too) and write and remove a probe file in it, before any work."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out, prefix=".mfpc-casadi-probe-") as probe:
            probe.write(b"probe")
    except OSError as err:
        if os.path.isfile(out):
            reason = "it is a file, not a folder"
        elif isinstance(err, NotADirectoryError):
            reason = "a folder on its path is a file"
        else:
            reason = err.strerror or str(err)
        raise UsageError(f"--out {out}: cannot write there ({reason}); "
                         "choose a writable folder with --out DIR") from None
    return out


def _run_files(name: str) -> list[str]:
    """The files ``run`` and ``reproduce`` write for the experiment ``name``, in ``--out``."""
    return [f"{name}.png", f"{name}.json"]


def _save_run(exp, result, out: Path) -> list[Path]:
    """Write ``NAME.png`` and ``NAME.json`` in ``out`` (atomically); returns both paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png, metrics = (out / name for name in _run_files(exp.name))
    fig = exp.figure(result)
    try:
        with atomic_path(png) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    atomic_write_text(metrics, json.dumps(result.metrics().to_dict(), indent=2))
    return [png, metrics]


def _list(args: argparse.Namespace) -> int:
    for name in experiments.names():
        print(f"{name:28s} {experiments.get(name).description}")
    return 0


def _run(args: argparse.Namespace) -> int:
    exp = experiments.get(args.name)
    out = _writable_out(args.out)
    result = exp.run(seed=args.seed)
    png, metrics = _save_run(exp, result, out)
    if args.json:
        print(json.dumps(result.metrics().to_dict(), indent=2))
    else:
        print(f"{exp.name}: {result.status}; wrote {png} and {metrics.name}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    exps = experiments.for_plant(args.plant)
    out = _writable_out(args.out)
    rows = summary_rows([e.run(seed=args.seed) for e in exps])
    write_summary(rows, out, stem=f"compare-{args.plant}")
    print(markdown_table(rows))
    return 0


# ------------------------------------------------------------------------ reproduce, manifest

def _utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _one_line(err: BaseException, limit: int | None = None) -> str:
    text = f"{type(err).__name__}: {' '.join(str(err).split())}"
    return text if limit is None or len(text) <= limit else text[: limit - 3] + "..."


class _Manifest:
    """``reproduce``'s record in ``out/manifest.json``, rewritten atomically after every change.

    Files are listed before they are written (so a hard kill cannot leave unlisted results) and
    pruned to those that exist once an experiment or the run has ended.
    """

    def __init__(self, out: Path, names: list[str], seed: int) -> None:
        import platform

        import casadi

        from . import __version__

        self.out = out
        self.data = {
            "command": "mfpc-casadi reproduce", "started": _utc_now(), "ended": None, "complete": False,
            "seed": seed, "versions": {"mfpc_casadi": __version__, "python": platform.python_version(),
                                       "numpy": np.__version__, "casadi": casadi.__version__},
            "experiments": [{"name": name, "status": "pending", "files": []} for name in names],
            "summary_files": [],
        }
        self.save()

    def save(self) -> None:
        atomic_write_text(self.out / MANIFEST, json.dumps(self.data, indent=2) + "\n")

    def existing(self, files: list[str]) -> list[str]:
        return [name for name in files if (self.out / name).is_file()]

    def start(self, index: int, files: list[str]) -> dict:
        entry = self.data["experiments"][index]
        entry.update(status="running", files=files)
        self.save()
        return entry

    def finish(self, complete: bool) -> None:
        for entry in self.data["experiments"]:
            entry["files"] = self.existing(entry["files"])
            if entry["status"] == "running":
                entry["status"] = "interrupted"
        self.data["summary_files"] = self.existing(self.data["summary_files"])
        self.data.update(ended=_utc_now(), complete=complete)
        self.save()


def _previous_files(out: Path) -> list[str]:
    """The files the manifest of an earlier ``reproduce`` in ``out`` lists (none without one)."""
    path = out / MANIFEST
    if not path.exists():
        return []
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
        lists = [e["files"] for e in old["experiments"]] + [old.get("summary_files", [])]
        if not all(isinstance(names, list) and all(isinstance(n, str) for n in names) for names in lists):
            raise ValueError("'files' must be lists of file names")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UsageError(f"cannot read the previous manifest {path} ({_one_line(err, 120)}); delete it and "
                         "the results it lists, or choose another folder with --out DIR") from None
    return [name for names in lists for name in names]


def _remove_written(out: Path, name: str) -> None:
    """Delete ``out/name`` if it is a plain file directly in ``out`` (never a folder, link or ``..``)."""
    if name in ("", ".", "..", MANIFEST) or Path(name).name != name or "/" in name or "\\" in name:
        return
    try:
        if stat.S_ISREG(os.lstat(out / name).st_mode):
            (out / name).unlink()
    except FileNotFoundError:
        pass


def _run_all(manifest: _Manifest, seed: int) -> tuple[list, list[str]]:
    """Run every experiment of the manifest; returns the results and the names that failed."""
    results, failed = [], []
    for index, entry in enumerate(manifest.data["experiments"]):
        name = entry["name"]
        exp = experiments.get(name)
        manifest.start(index, _run_files(name))
        try:
            result = exp.run(seed=seed)
            _save_run(exp, result, manifest.out)
        except Exception as err:  # recorded, reported, and the other experiments still run
            entry.update(status="failed", error=_one_line(err), files=manifest.existing(entry["files"]))
            manifest.save()
            failed.append(name)
            print(f"mfpc-casadi: error: experiment {name} failed ({_one_line(err, 300)}); "
                  f"`mfpc-casadi run {name}` shows the traceback", file=sys.stderr)
            continue
        entry["status"] = result.status
        manifest.save()
        results.append(result)
        print(f"{name}: {result.status}", flush=True)
    return results, failed


def _write_tables(manifest: _Manifest, results: list) -> None:
    """``summary.csv/.md`` of every result and ``compare-PLANT.csv/.md`` per plant."""
    rows = summary_rows(results)
    plants = sorted({experiments.get(r.experiment_name).plant_key for r in results})
    stems = ["summary"] + [f"compare-{plant}" for plant in plants]
    manifest.data["summary_files"] = [stem + ext for stem in stems for ext in (".csv", ".md")]
    manifest.save()
    write_summary(rows, manifest.out)
    for plant in plants:
        plant_rows = [row for row, r in zip(rows, results)
                      if experiments.get(r.experiment_name).plant_key == plant
                      and experiments.get(r.experiment_name).in_comparison]
        write_summary(plant_rows, manifest.out, stem=f"compare-{plant}")


def _reproduce(args: argparse.Namespace) -> int:
    names = experiments.names()
    out = _writable_out(args.out)
    for name in _previous_files(out):
        _remove_written(out, name)
    manifest = _Manifest(out, names, args.seed)
    try:
        results, failed = _run_all(manifest, args.seed)
        _write_tables(manifest, results)
    except BaseException:
        manifest.finish(complete=False)
        raise
    manifest.finish(complete=not failed)
    print(f"wrote {out / 'summary.csv'}, {out / 'summary.md'} and {out / MANIFEST}")
    if failed:
        print(f"mfpc-casadi: error: {len(failed)} of {len(names)} experiments failed: {', '.join(failed)}",
              file=sys.stderr)
    return 1 if failed else 0


_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "list": _list, "run": _run, "compare": _compare, "reproduce": _reproduce}


def _silence_stdout() -> None:
    """After EPIPE, point stdout at devnull so the interpreter's last flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor (e.g. captured in tests)
        pass


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 bad names or options, 130 Ctrl-C, 1 other failures)."""
    args = _parser().parse_args(argv)
    try:
        code = _COMMANDS[args.command](args)
        sys.stdout.flush()  # inside the try: a closed pipe must fail here, not at exit
        return code
    except KeyboardInterrupt:
        print("mfpc-casadi: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`| head`): stop quietly, see "Note on SIGPIPE"
        _silence_stdout()
        return 1
    except (experiments.UnknownExperimentError, UsageError) as err:
        print(f"mfpc-casadi: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
