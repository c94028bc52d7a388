"""The ``mfpc-casadi`` command: list, run, reproduce and compare the named experiments; codegen.

Errors are one line on stderr: ``mfpc-casadi: error: ...`` with exit code 2 for bad names or
options (an unwritable ``--out`` is found before anything is computed), ``mfpc-casadi:
interrupted`` with exit code 130 on Ctrl-C (while parsing the arguments too; during the imports
the launcher :mod:`mfpc_casadi_cli` says it), ``mfpc-casadi: cannot write PATH: No space left on
device`` with exit code 2 on a full disk. Output closed early (``... --json | head -n 1``) ends
the command quietly with exit code 1. Every file is written atomically (:mod:`mfpc_casadi.core.files`).

``reproduce`` keeps ``manifest.json`` in its output folder: what ran, the status and the files of
each experiment, start and end times (UTC), seed and versions, and ``"complete"``. It is rewritten
after every experiment, and ``complete`` becomes true only when every experiment succeeded and all
tables were written. A new ``reproduce`` first deletes the files the previous manifest lists (and
no others), and the hidden temporary files a killed run left there, so old results never stay
next to a new summary. An experiment that raises is recorded as ``"failed"`` with its error,
reported in one line, and the others still run (exit code 1); a full disk stops the run.
After the experiments it runs the robustness studies (:mod:`mfpc_casadi.reproduce.robustness`; listed under
``"studies"`` in the manifest) at a reduced size, or at full size with ``--full``; ``--seeds N``
sets their number of noise seeds and ``--workers N`` / ``--scheduler ADDRESS`` where their runs go.
Last come the identification studies (:mod:`mfpc_casadi.reproduce.identification`; under
``"identifications"``): models fitted to data, scored free-run; ``run NAME`` runs one of them.
With two workers or more (the default on two cores), the trainings start first, on two worker
processes of their own, and overlap the rest: the identification studies, and the models the
learned experiments fit (their ``train``, into the fit cache; not with the cache off); such an
experiment runs between the studies once its training has ended (its place in the manifest and
the tables does not change). The manifest's ``"seconds"`` says where the time went (each
experiment, study and identification has its own ``seconds``), and the run ends with a line saying it.

``compare PLANT`` runs the registered experiments of a built-in plant (``cstr``, ``two_tanks``),
one run each, and writes ``compare-PLANT.csv/.md``. ``compare path/to/study.py[:function]`` or
``compare package.module[:function]`` calls the function (default ``study``), which returns
``(plant, controllers, scenarios)``, runs :func:`mfpc_casadi.compare` on it (``--seeds N``,
``--workers N`` for a process pool, ``--scheduler ADDRESS`` for a running dask scheduler,
``--store DIR`` to keep every finished run and resume), saves the :class:`~mfpc_casadi.Comparison`
in ``--out`` (default ``results/<study name>``) and prints a compact Markdown summary per
controller and scenario: runs, diverged, failed, each output's median IAE, each input's
chattering count (where the metrics flag it) and median total variation, the median controller
step (:func:`~mfpc_casadi.comparison.tables.compact_summary`; ``compare PLANT`` prints the same columns
per experiment). ``--columns h2.final_abs_error,...`` adds columns, ``--columns all`` prints
every one (the saved tables always have them all); ``--json`` prints the whole summary as JSON,
with no progress bar. A study that cannot be loaded, a function that does not
return the triple and settings :func:`~mfpc_casadi.compare` refuses are usage errors (exit 2);
a run that fails inside the study is a row of the table, not an error.

``codegen EXPERIMENT --out DIR`` writes the experiment's controller as dependency-free C
(:func:`mfpc_casadi.generate_c`: ``NAME.h``, ``NAME.c``, ``NAME.json``; ``--name`` the C prefix,
default the experiment's name with ``-`` as ``_``; ``--precision double|float``) for the setup the
experiment runs with, and prints the files and ``sizeof(NAME_state)`` (measured by compiling the
code with ``cc``; without a compiler the size is reported as not measured and the files are still
written). A controller that cannot be generated (an MPC, constrained loops in float...) or a
prefix that is not a C identifier is a usage error (exit 2), found before anything is written.
"""

from __future__ import annotations

import argparse
import contextlib
import concurrent.futures
import errno
import importlib
import importlib.util
import json
import math
import os
import pickle
import stat
import sys
import tempfile
import time
import traceback
import warnings
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from mfpc_casadi.comparison.grids import nominal_scenario
from mfpc_casadi.comparison.tables import compact_rows, compact_summary, markdown_table, write_summary
from mfpc_casadi.core.files import atomic_path, atomic_write_text, remove_stale_temporaries
from mfpc_casadi.reproduce import experiments
from mfpc_casadi.reproduce import identification as identification_studies
from mfpc_casadi.reproduce import robustness, studies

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


def _count(option: str) -> Callable[[str], int]:
    """An argparse type: a positive whole number (``--seeds 20``, ``--workers 2``)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"invalid {option} {text!r}: a positive whole number, e.g. {option} 2")
        return value
    return parse


def _column_list(text: str) -> tuple[str, ...]:
    """``--columns``: ``all`` or comma-separated column names."""
    names = tuple(c.strip() for c in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r} has an empty name: give comma-separated column names "
                                         "(e.g. h2.final_abs_error,u.saturation_fraction) or 'all'")
    return names


def _printed_table(args: argparse.Namespace, out: Path, compact: Callable[[tuple], str],
                   full: Callable[[], str]) -> str:
    """The table ``compare`` prints: compact by default, with ``--columns`` added, or ``full()``
    for ``--columns all``; an unknown column is a usage error naming the ones there are (the
    files in ``out`` are written by then: a long study is not lost to a typo)."""
    extra = args.columns or ()
    if extra == ("all",):
        return full()
    try:
        return compact(extra)
    except KeyError as err:
        raise UsageError(f"--columns: {err.args[0]} (the tables are written in {out})") from None


def _executor_options(command: argparse.ArgumentParser, default: str = "here, one after the other") -> None:
    where = command.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_count("--workers"), metavar="N",
                       help=f"run on N worker processes (a ProcessPoolExecutor; default: {default})")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on a running dask scheduler, e.g. tcp://127.0.0.1:8786 (pip install mfpc-casadi[distributed])")


def _benchmark_options(sub) -> None:
    bench = sub.add_parser("benchmark", help="the benchmark suite: every controller family on the canonical plants, "
                                             "a leaderboard and a figure per plant")
    size = bench.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true",
                      help="short tasks, the committed tuned settings (the default; a few minutes)")
    size.add_argument("--full", action="store_true",
                      help="whole tasks, every family tuned here with --budget trials (long: use --scheduler and --store)")
    bench.add_argument("--plants", type=_column_list, metavar="NAMES",
                       help="comma-separated benchmark names (default: all; see mfpc-casadi list)")
    bench.add_argument("--families", type=_column_list, metavar="NAMES",
                       help="comma-separated controller families (default: all)")
    bench.add_argument("--budget", type=_count("--budget"), metavar="N",
                       help="tuning trials per family with --full (default 10, the same for every family)")
    bench.add_argument("--seeds", type=_count("--seeds"), metavar="N",
                       help="evaluation noise seeds 0 .. N-1 (default 1, with --full 3)")
    _executor_options(bench, default="the cores, at most 2")
    bench.add_argument("--store", type=Path, metavar="DIR",
                       help="keep every finished run in DIR; the same command again resumes from it")
    bench.add_argument("--out", type=Path, default=Path("results") / "benchmarks",
                       help="output folder (default: results/benchmarks)")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mfpc-casadi", description="Model-free predictive control, HEOL and MPC experiments.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the experiment and study names")
    run = sub.add_parser("run", help="run one experiment, write its figure and metrics")
    run.add_argument("name")
    run.add_argument("--json", action="store_true", help="print the metrics JSON on stdout")
    rep = sub.add_parser("reproduce", help="run every experiment and robustness study: figures, tables, manifest.json")
    rep.add_argument("--full", action="store_true",
                     help="robustness studies at full size (the whole grids, 20 noise seeds; default: reduced)")
    rep.add_argument("--seeds", type=_count("--seeds"), metavar="N",
                     help="noise seeds of the robustness studies: --seed .. --seed+N-1 (default 1, with --full 20)")
    _executor_options(rep, default="the cores, at most 2")
    cmp_ = sub.add_parser("compare", help="compare controllers: a built-in plant's experiments, or your own study")
    cmp_.add_argument("target", metavar="PLANT|STUDY",
                      help="a built-in plant (cstr, two_tanks), or a study: path/to/study.py[:function] or "
                           "package.module[:function], whose function (default: study) returns "
                           "(plant, controllers, scenarios)")
    cmp_.add_argument("--seeds", type=_count("--seeds"), metavar="N",
                      help="a study's noise seeds: --seed .. --seed+N-1 (default 1)")
    _executor_options(cmp_)
    cmp_.add_argument("--store", type=Path, metavar="DIR",
                      help="keep every finished run of a study in DIR; the same command again runs only what is missing")
    cmp_.add_argument("--json", action="store_true", help="print the table (a study: its summary) as JSON, no progress bar")
    cmp_.add_argument("--columns", type=_column_list, metavar="COLS",
                      help="more columns in the printed table, comma-separated (e.g. h2.final_abs_error,"
                           "u.saturation_fraction), or 'all' for every column (the saved tables and --json have them all)")
    gen = sub.add_parser("codegen", help="write an experiment's controller as dependency-free C (NAME.h, NAME.c)")
    gen.add_argument("experiment", metavar="EXPERIMENT", help="an experiment with an iP, MFPC or HEOL controller, "
                                                              "e.g. two_tanks-mfpc (see mfpc-casadi list)")
    gen.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder of the generated files")
    gen.add_argument("--name", metavar="NAME",
                     help="C prefix of the files and functions (default: EXPERIMENT with - as _)")
    gen.add_argument("--precision", choices=("double", "float"), default="double",
                     help="arithmetic of the generated code (default double: the Python controller to rounding)")
    _benchmark_options(sub)
    for command in (run, rep, cmp_):
        default = None if command is cmp_ else Path("results")
        command.add_argument("--out", type=Path, default=default,
                             help="output folder (default: results" + (", a study: results/<study name>)" if command is cmp_ else ")"))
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
    for name in studies.names():
        where = "reproduce --full" if studies.get(name).full_only else "reproduce"
        print(f"{name:28s} (study, in {where}) {studies.get(name).description}")
    for name in identification_studies.names():
        print(f"{name:28s} (identification, in reproduce) {identification_studies.get(name).description}")
    from mfpc_casadi.benchmarks import cases

    for name in cases.names():
        print(f"{name:28s} (benchmark) {cases.get(name).title}: {cases.get(name).what_it_tests}")
    return 0


def _run_identification(name: str, out: Path) -> list[Path]:
    """Run the identification study ``name`` and write its files in ``out``."""
    return _save_identification(name, identification_studies.get(name).run(), out)


def _save_identification(name: str, report, out: Path) -> list[Path]:
    """Print the identification study ``name``'s scores and write its files in ``out``."""
    study = identification_studies.get(name)
    for m in report.models:
        print(f"{name}: {m.name}: validation RMSE {m.rmse_after_warmup:.3f} after the warm-up "
              f"({m.rmse_all:.3f} over all), {m.parameters} parameters, {m.training_s:.1f} s", flush=True)
    return study.save(report, out)


def _run(args: argparse.Namespace) -> int:
    if args.name in studies.names():
        function = args.name.replace("-", "_")
        raise UsageError(f"{args.name} is a robustness study: `mfpc-casadi reproduce` runs it (--full for the "
                         f"whole grid), `mfpc-casadi compare mfpc_casadi.reproduce.robustness:{function}` runs its grid")
    if args.name in identification_studies.names():
        paths = _run_identification(args.name, _writable_out(args.out))
        print(f"{args.name}: wrote {', '.join(str(p) for p in paths)}")
        return 0
    exp = experiments.get(args.name)
    out = _writable_out(args.out)
    result = exp.run(seed=args.seed)
    png, metrics = _save_run(exp, result, out)
    if args.json:
        print(json.dumps(result.metrics().to_dict(), indent=2))
    else:
        print(f"{exp.name}: {result.status}; wrote {png} and {metrics.name}")
    return 0


# --------------------------------------------------------------------------------- compare

_STUDY_ONLY = ("seeds", "workers", "scheduler", "store")


def _jsonable(value):
    """``value`` with non-finite floats as ``None`` (JSON has no NaN or Infinity)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalars
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _compare(args: argparse.Namespace) -> int:
    target = _StudyTarget.parse(args.target)
    if target is None:
        return _compare_plant(args)
    return _compare_study(args, target)


def _compare_plant(args: argparse.Namespace) -> int:
    """``compare PLANT``: the registered experiments of a built-in plant, one run each."""
    given = [f"--{name}" for name in _STUDY_ONLY if getattr(args, name) is not None]
    try:
        exps = experiments.for_plant(args.target)
    except experiments.UnknownExperimentError as err:
        raise UsageError(f"{err}; or give a study: path/to/study.py or package.module:function") from None
    if given:
        raise UsageError(f"{', '.join(given)} apply to a study (path/to/study.py or package.module:function); "
                         f"`compare {args.target}` runs the registered {args.target} experiments once each (--seed)")
    out = _writable_out(args.out or Path("results"))
    rows = experiments.comparison_rows([e.run(seed=args.seed) for e in exps])
    write_summary(rows, out, stem=f"compare-{args.target}")
    print(json.dumps(_jsonable(rows), indent=2) if args.json else
          _printed_table(args, out, lambda extra: markdown_table(compact_rows(rows, extra=extra)),
                         lambda: markdown_table(rows)))
    return 0


@dataclass(frozen=True)
class _StudyTarget:
    """Where a study function lives: a file (``path``) or a module (``module``), and its name."""

    text: str
    function: str
    path: Path | None = None
    module: str | None = None

    @classmethod
    def parse(cls, text: str) -> "_StudyTarget | None":
        """The study ``text`` names, or None for a plant name (no ``.py``, ``/``, ``.`` or ``:``)."""
        source, function = text, "study"
        if ":" in text:
            left, _, right = text.rpartition(":")
            if right.isidentifier() and left:
                source, function = left, right
            elif not Path(text).is_file():
                raise UsageError(f"study {text!r}: after the ':' comes a function name, "
                                 "e.g. path/to/study.py:study or package.module:study")
        if source.endswith(".py") or "/" in source or os.sep in source or Path(source).is_file():
            path = Path(source)
            if not path.is_file():
                raise UsageError(f"study file {source} not found (give path/to/study.py or package.module:function)")
            return cls(text, function, path=path)
        if ":" in text or "." in source:
            if not all(part.isidentifier() for part in source.split(".")):
                raise UsageError(f"study {text!r}: {source!r} is not a module name (package.module:function)")
            return cls(text, function, module=source)
        return None

    @property
    def name(self) -> str:
        """The study's name: the function's, or the file's (module's) for the default ``study``."""
        if self.function != "study":
            return self.function
        return self.path.stem if self.path is not None else self.module.rpartition(".")[2]

    @property
    def module_name(self) -> str:
        """The name a study file is imported under (also in worker processes)."""
        stem = "".join(c if c.isalnum() else "_" for c in self.path.stem)
        return f"_mfpc_study_{stem}"


def _import_study_file(path: str, name: str):
    """Import the file ``path`` as module ``name`` (kept in ``sys.modules``, so its functions
    pickle by reference); its folder goes first on ``sys.path``, as for ``python path``. Also the
    initializer of worker processes."""
    known = sys.modules.get(name)
    if known is not None and Path(getattr(known, "__file__", "")).resolve() == Path(path).resolve():
        return known  # e.g. a forked worker process
    folder = str(Path(path).resolve().parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def _where(err: BaseException) -> str:
    """`` (file:line)`` of the innermost frame of an error (or of a SyntaxError's location)."""
    if isinstance(err, SyntaxError) and err.filename:
        return f" ({err.filename}:{err.lineno})"
    frames = traceback.extract_tb(err.__traceback__)
    return f" ({frames[-1].filename}:{frames[-1].lineno})" if frames else ""


def _load_study(target: _StudyTarget):
    """Import the study and call its function; ``(plant, controllers, scenarios)``."""
    try:
        if target.path is not None:
            module = _import_study_file(str(target.path), target.module_name)
        else:
            if os.getcwd() not in sys.path:  # `package.module` relative to here, as `python -m` does
                sys.path.insert(0, os.getcwd())
            module = importlib.import_module(target.module)
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001 - the user's code: one line, exit 2
        raise UsageError(f"cannot import study {target.text}: {_one_line(err, 300)}{_where(err)}") from None
    function = getattr(module, target.function, None)
    if not callable(function):
        raise UsageError(f"study {target.text}: no function {target.function!r} in it (define "
                         f"`def {target.function}(): return plant, controllers, scenarios`)")
    try:
        parts = function()
    except KeyboardInterrupt:
        raise
    except Exception as err:  # noqa: BLE001
        raise UsageError(f"study {target.text}: {target.function}() raised {_one_line(err, 300)}{_where(err)}") from None
    if not (isinstance(parts, tuple) and len(parts) == 3):
        got = f"a tuple of {len(parts)}" if isinstance(parts, tuple) else type(parts).__name__
        raise UsageError(f"study {target.text}: {target.function}() returned {got}; "
                         "it must return (plant, controllers, scenarios)")
    return parts


def _scenario_items(scenarios) -> list:
    """``[(name, Scenario), ...]`` of what compare takes (a Scenario, a mapping, pairs)."""
    from mfpc_casadi.core.scenario import Scenario

    if isinstance(scenarios, Scenario):
        return [(scenarios.name or "scenario", scenarios)]
    return list(scenarios.items()) if hasattr(scenarios, "items") else list(scenarios)


def _check_picklable(plant, controllers, scenarios, dumps, where: str) -> None:
    """Everything sent to workers must pickle: say which item does not, before any run."""
    items = [("the plant", plant)]
    items += [(f"controller {name!r}", f) for name, f in (controllers.items() if hasattr(controllers, "items") else controllers)]
    items += [(f"scenario {name!r}", sc) for name, sc in _scenario_items(scenarios)]
    for label, item in items:
        try:
            dumps(item)
        except Exception as err:  # noqa: BLE001 - pickle raises several kinds
            raise UsageError(f"{where}: {label} cannot be sent to the workers ({_one_line(err, 200)}); make "
                             "controller factories (and set-point functions) module-level functions "
                             "(or functools.partial of them), not lambdas or local functions") from None


def _need_distributed(args: argparse.Namespace) -> None:
    if getattr(args, "scheduler", None) and importlib.util.find_spec("distributed") is None:
        raise UsageError("--scheduler needs dask's distributed scheduler, which is not installed: "
                         "pip install mfpc-casadi[distributed]")


def _stop_pool(pool) -> None:
    """Cancel what has not started and end the worker processes (Ctrl-C, an error)."""
    processes = list(getattr(pool, "_processes", {}).values())  # no public way to end running workers
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()


@contextlib.contextmanager
def _executor(args: argparse.Namespace, check=None, target: _StudyTarget | None = None):
    """The executor ``--workers`` or ``--scheduler`` asks for (None: run here).

    ``check(dumps, where)`` is called with the serializer the executor uses, before any run.
    """
    if getattr(args, "workers", None):
        if check is not None:
            check(pickle.dumps, f"--workers {args.workers}")
        from concurrent.futures import ProcessPoolExecutor

        init = dict(initializer=_import_study_file, initargs=(str(target.path), target.module_name)) \
            if target is not None and target.path is not None else {}
        pool = ProcessPoolExecutor(max_workers=args.workers, **init)
        try:
            yield pool
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)
    elif getattr(args, "scheduler", None):
        _need_distributed(args)
        import cloudpickle
        import distributed

        if check is not None:
            check(cloudpickle.dumps, f"--scheduler {args.scheduler}")
        try:
            client = distributed.Client(args.scheduler, timeout=10, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            raise UsageError(f"--scheduler {args.scheduler}: cannot connect ({_one_line(err, 200)}); start one "
                             "with `dask scheduler` and `dask worker ADDRESS`, and give its address, "
                             "e.g. tcp://127.0.0.1:8786") from None
        try:
            if target is not None and target.path is not None:
                _upload_study_file(client, target)
            yield client.get_executor(pure=False)  # pure=True would merge runs with equal arguments
        finally:
            client.close()
    else:
        yield None


def _upload_study_file(client, target: _StudyTarget) -> None:
    """Send a study file to the dask workers under the module name it has here, so that what
    pickles by reference to it (factories, set-point functions) unpickles there."""
    with tempfile.TemporaryDirectory(prefix="mfpc-casadi-study-") as folder:
        copy = Path(folder) / f"{target.module_name}.py"
        copy.write_text(target.path.read_text(encoding="utf-8"), encoding="utf-8")
        client.upload_file(str(copy), load=False)


def _compare_study(args: argparse.Namespace, target: _StudyTarget) -> int:
    """``compare path/to/study.py[:function]`` / ``package.module[:function]``: mc.compare and save."""
    from mfpc_casadi.comparison.runner import StudyError, compare
    from mfpc_casadi.design.loop_interaction import CouplingWarning

    _need_distributed(args)
    out = _writable_out(args.out or Path("results") / target.name)
    plant, controllers, scenarios = _load_study(target)
    seeds = list(range(args.seed, args.seed + (args.seeds or 1)))
    check = lambda dumps, where: _check_picklable(plant, controllers, scenarios, dumps, where)  # noqa: E731
    started = time.perf_counter()
    try:
        with _executor(args, check, target) as executor:
            cmp = compare(plant, controllers, scenarios, seeds=seeds, executor=executor, store=args.store,
                          progress=False if args.json else None)
    except StudyError as err:
        raise UsageError(f"study {target.text}: {err}") from None
    except KeyboardInterrupt as err:
        if args.store is not None:
            err.hint = f"finished runs are kept in {args.store}; the same command resumes"
        raise
    seconds = time.perf_counter() - started
    # The overlay figure needs time series: the nominal scenario's first seed again, kept whole.
    first_name = nominal_scenario(list(dict.fromkeys(cmp.table["scenario"])))
    first = dict(_scenario_items(scenarios))[first_name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CouplingWarning)  # said once, by the study's compare
        cmp.results = compare(plant, controllers, {first_name: first}, seeds=seeds[:1], keep="results",
                              progress=False).results
    files = cmp.save(out)
    t = cmp.table
    counts = dict(runs=len(t), diverged=int(t["diverged"].sum()), failed=int(t["failed"].sum()),
                  reused_runs=cmp.reused_runs)
    reused = "" if args.store is None else f"; {cmp.reused_runs} of {len(t)} runs reused from store {args.store}"
    if args.json:
        print(json.dumps(_jsonable({"study": target.name, "plant": plant.name, **counts, "seeds": seeds,
                                    "seconds": round(seconds, 3), "out": str(out), "files": [p.name for p in files],
                                    "interaction": cmp.interaction,
                                    "summary": cmp.summary().to_dict("records")}), indent=2))
    else:
        compact = lambda extra: markdown_table(compact_summary(t, extra=extra).to_dict("records"))  # noqa: E731
        print(_printed_table(args, out, compact, cmp.to_markdown))
        if cmp.interaction:
            print(cmp.interaction, file=sys.stderr)
        print(f"{target.name}: {counts['runs']} runs ({counts['diverged']} diverged, {counts['failed']} failed) "
              f"in {seconds:.1f} s{reused}; wrote {', '.join(p.name for p in files)} in {out}")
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

    def __init__(self, out: Path, names: list[str], seed: int, study_names: list[str] | None = None,
                 study_size: str = "reduced", study_seeds: list[int] | None = None,
                 identification_names: list[str] | None = None) -> None:
        import platform

        import casadi

        from mfpc_casadi import __version__

        self.out = out
        self.data = {
            "command": "mfpc-casadi reproduce", "started": _utc_now(), "ended": None, "complete": False,
            "seed": seed, "versions": {"mfpc_casadi": __version__, "python": platform.python_version(),
                                       "numpy": np.__version__, "casadi": casadi.__version__},
            "experiments": [{"name": name, "status": "pending", "files": []} for name in names],
            "summary_files": [],
            "studies": [{"name": name, "status": "pending", "files": []} for name in study_names or []],
            "study_size": study_size, "study_seeds": list(study_seeds or []),
            "identifications": [{"name": name, "status": "pending", "files": []}
                                for name in identification_names or []],
            "benchmarks": [{"name": BENCHMARK_ENTRY, "status": "pending", "files": []}],
        }
        self.save()

    def save(self) -> None:
        atomic_write_text(self.out / MANIFEST, json.dumps(self.data, indent=2) + "\n")

    def existing(self, files: list[str]) -> list[str]:
        return [name for name in files if (self.out / name).is_file()]

    def start(self, index: int, files: list[str], kind: str = "experiments") -> dict:
        entry = self.data[kind][index]
        entry.update(status="running", files=files)
        self.save()
        return entry

    def fail(self, entry: dict, err: BaseException) -> None:
        """Record that ``entry`` raised ``err``: status, one-line error, the files it did write."""
        entry.update(status="failed", error=_one_line(err), files=self.existing(entry["files"]))
        self.save()

    def finish(self, complete: bool) -> None:
        for entry in (self.data["experiments"] + self.data["studies"] + self.data["identifications"]
                      + self.data["benchmarks"]):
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
        entries = (old["experiments"] + old.get("studies", []) + old.get("identifications", [])
                   + old.get("benchmarks", []))
        lists = [e["files"] for e in entries] + [old.get("summary_files", [])]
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


def _no_room(err: BaseException) -> bool:
    """Whether ``err`` says the storage is full (every later write would fail the same way)."""
    return isinstance(err, OSError) and err.errno in _NO_ROOM


def _stop_if_no_room(err: BaseException) -> None:
    """Re-raise a full disk: it is not one experiment's failure, the run cannot go on."""
    if _no_room(err):
        raise err


def _run_experiment(manifest: _Manifest, index: int, seed: int):
    """Run the manifest's experiment ``index`` and write its files; its result, or None if it failed
    (recorded, reported: the other experiments still run)."""
    entry = manifest.data["experiments"][index]
    name = entry["name"]
    exp = experiments.get(name)
    manifest.start(index, _run_files(name))
    started = time.perf_counter()
    try:
        result = exp.run(seed=seed)
        _save_run(exp, result, manifest.out)
    except Exception as err:  # recorded, reported, and the other experiments still run
        _stop_if_no_room(err)
        manifest.fail(entry, err)
        print(f"mfpc-casadi: error: experiment {name} failed ({_one_line(err, 300)}); "
              f"`mfpc-casadi run {name}` shows the traceback", file=sys.stderr)
        return None
    entry.update(status=result.status, seconds=round(time.perf_counter() - started, 1))
    manifest.save()
    print(f"{name}: {result.status}", flush=True)
    return result


class _ExperimentRuns:
    """The manifest's experiments, run here in its order, except those whose model trains on a
    worker (:class:`_Background`): each of those runs at the first :meth:`run_ready` after its
    training has ended, so the experiments before it never wait for a training."""

    def __init__(self, manifest: _Manifest, seed: int, background: "_Background") -> None:
        self.manifest, self.seed, self.background = manifest, seed, background
        entries = manifest.data["experiments"]
        self.waiting = [i for i, e in enumerate(entries) if e["name"] in background.trainings]
        self.todo = [i for i in range(len(entries)) if i not in self.waiting]
        self.results: dict[int, object] = {}

    def run_ready(self, wait: bool = False) -> None:
        """Run what has not run and can: every waiting experiment whose training ended (with
        ``wait``, every one, after its training)."""
        for index in self.todo:
            self.results[index] = _run_experiment(self.manifest, index, self.seed)
        self.todo = []
        for index in list(self.waiting):
            training = self.background.trainings[self.manifest.data["experiments"][index]["name"]]
            if not (wait or training.done()):
                continue
            concurrent.futures.wait([training])  # a failed training is no error here: the run fits itself
            self.waiting.remove(index)
            self.results[index] = _run_experiment(self.manifest, index, self.seed)

    def outcome(self) -> tuple[list, list[str]]:
        """The results in the manifest's order, and the names of the experiments that failed."""
        entries = self.manifest.data["experiments"]
        results = [self.results[i] for i in sorted(self.results) if self.results[i] is not None]
        return results, [e["name"] for e in entries if e["status"] == "failed"]


def _write_tables(manifest: _Manifest, results: list) -> None:
    """``summary.csv/.md`` of every result and ``compare-PLANT.csv/.md`` per plant."""
    rows = experiments.comparison_rows(results)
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


def _save_study(study, cmp, out: Path, heading: str) -> None:
    """``NAME.csv`` (every run), ``NAME.md`` (the summary) and ``NAME.png`` (the bands), atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    csv_name, md_name, png_name = study.files
    atomic_write_text(out / csv_name, cmp.table.to_csv(index=False))
    atomic_write_text(out / md_name, f"{heading}\n\n{study.summary_markdown(cmp)}")
    fig = study.figure(cmp)
    try:
        with atomic_path(out / png_name) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


def _run_studies(manifest: _Manifest, args: argparse.Namespace, between: Callable[[], None]) -> list[str]:
    """Run every robustness study of the manifest, calling ``between()`` before each; returns the
    names that failed."""
    failed = []
    size = robustness.FULL if args.full else robustness.REDUCED
    seeds = manifest.data["study_seeds"]
    with _executor(args) as executor:
        for index, entry in enumerate(manifest.data["studies"]):
            between()
            name = entry["name"]
            study = studies.get(name)
            manifest.start(index, study.files, kind="studies")
            started = time.perf_counter()
            try:
                cmp = study.run(size, seeds=seeds, executor=executor)
                t = cmp.table
                which = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}..{seeds[-1]}"
                heading = (f"{name}: {manifest.data['study_size']} size, {len(t)} runs, noise {which} "
                           f"(noise-free scenarios: seed {seeds[0]} only); "
                           f"`mfpc-casadi reproduce{' --full' if args.full else ''}`")
                _save_study(study, cmp, manifest.out, heading)
            except Exception as err:  # recorded, reported, and the other studies still run
                _stop_if_no_room(err)
                manifest.fail(entry, err)
                failed.append(name)
                print(f"mfpc-casadi: error: study {name} failed ({_one_line(err, 300)})", file=sys.stderr)
                continue
            seconds = time.perf_counter() - started
            entry.update(status="ok", runs=len(t), diverged=int(t["diverged"].sum()),
                         failed_runs=int(t["failed"].sum()), seconds=round(seconds, 1))
            manifest.save()
            print(f"{name}: ok, {len(t)} runs ({entry['diverged']} diverged, {entry['failed_runs']} failed) "
                  f"in {seconds:.0f} s", flush=True)
    return failed


#: ``reproduce``'s entry of the benchmark suite in the manifest, and the prefix of its files.
BENCHMARK_ENTRY = "benchmark --quick"
BENCHMARK_PREFIX = "benchmark-"


def _run_benchmark_suite(manifest: _Manifest, args: argparse.Namespace) -> list[str]:
    """The quick benchmark suite (:func:`mfpc_casadi.benchmarks.run_benchmarks`), its files in the
    output folder (``benchmark-leaderboard.csv/.md``, ``benchmark-<plant>.png``); returns
    ``[BENCHMARK_ENTRY]`` when it failed (recorded and reported), else ``[]``."""
    from mfpc_casadi.benchmarks import cases
    from mfpc_casadi.benchmarks.suite import run_benchmarks

    if not cases.names():  # nothing registered (a trimmed install, a test's stand-in registry)
        manifest.data["benchmarks"][0].update(status="skipped", reason="no benchmark is registered")
        manifest.save()
        return []
    files = [f"{BENCHMARK_PREFIX}leaderboard.csv", f"{BENCHMARK_PREFIX}leaderboard.md",
             *[f"{BENCHMARK_PREFIX}{name}.png" for name in cases.names()]]
    entry = manifest.start(0, files, kind="benchmarks")
    started = time.perf_counter()
    try:
        with _executor(args) as executor:
            board = run_benchmarks(size="quick", executor=executor, progress=False)
        board.write(manifest.out, prefix=BENCHMARK_PREFIX)
    except Exception as err:  # recorded, reported, like a study
        _stop_if_no_room(err)
        manifest.fail(entry, err)
        print(f"mfpc-casadi: error: the benchmark suite failed ({_one_line(err, 300)})", file=sys.stderr)
        return [BENCHMARK_ENTRY]
    t = board.table
    entry.update(status="ok", rows=len(t), applies=int(t["applies"].sum()),
                 seconds=round(time.perf_counter() - started, 1), files=manifest.existing(files))
    manifest.save()
    print(f"{BENCHMARK_ENTRY}: ok, {len(t)} rows ({int(t['applies'].sum())} apply) in {entry['seconds']:.0f} s",
          flush=True)
    return []


def _run_identifications(manifest: _Manifest, background: "_Background") -> list[str]:
    """Run every identification study of the manifest (or take its report from the worker that ran
    it, :class:`_Background`) and write its files; returns the names that failed."""
    failed = []
    for index, entry in enumerate(manifest.data["identifications"]):
        name = entry["name"]
        manifest.start(index, identification_studies.get(name).files, kind="identifications")
        try:
            seconds = _identification(name, manifest.out, background)
        except Exception as err:  # recorded, reported, and the rest still runs
            _stop_if_no_room(err)
            manifest.fail(entry, err)
            failed.append(name)
            print(f"mfpc-casadi: error: identification {name} failed ({_one_line(err, 300)}); "
                  f"`mfpc-casadi run {name}` shows the traceback", file=sys.stderr)
            continue
        entry.update(status="ok", seconds=round(seconds, 1))
        manifest.save()
    return failed


def _identification(name: str, out: Path, background: "_Background") -> float:
    """Run the identification study ``name``, or take its report from the worker that ran it, and
    write its files; the seconds it took (on a worker: its run's, not the wait for it)."""
    future = background.identifications.get(name)
    if future is None:
        started = time.perf_counter()
        _run_identification(name, out)
        return time.perf_counter() - started
    report, seconds = future.result()  # raises the worker's error
    started = time.perf_counter()
    _save_identification(name, report, out)
    return seconds + time.perf_counter() - started


# ------------------------------------------------------------------------ reproduce, background

def _timed(function: Callable[[], object]) -> tuple[object, float]:
    """``(function(), seconds)``: what a background worker returns, so that the manifest records the
    work's time, not the wait for it."""
    started = time.perf_counter()
    return function(), time.perf_counter() - started


def _pickles(function) -> bool:
    """Whether ``function`` can be sent to a worker process (a test's local stand-in cannot)."""
    try:
        pickle.dumps(function)
    except Exception:  # noqa: BLE001 - pickle raises several kinds
        return False
    return True


class _Background:
    """The trainings ``reproduce`` starts first, on worker processes of their own, so that they
    overlap the experiments and the studies (whose runs leave a core idle at the end of every
    grid): the learned experiments' ``train`` (it fills the fit cache, which the experiment then
    loads; not without the cache) and the identification studies (the worker returns the
    report). What they need is sent to the workers (``exp.train``, ``study.run``), never looked up
    there; a ``run`` that does not pickle runs here at its turn, as without workers.

    Attributes
    ----------
    trainings : dict
        Experiment name -> future of ``(None, seconds)``.
    identifications : dict
        Identification study name -> future of ``(IdentificationReport, seconds)``.
    """

    def __init__(self, args: argparse.Namespace, names: list[str], identification_names: list[str]) -> None:
        from mfpc_casadi.learning.cache import cache_folder

        self.pool, self.trainings, self.identifications = None, {}, {}
        if (args.workers or 0) < 2:  # one core, one worker or dask: everything in its turn, as before
            return
        train = {name: getattr(experiments.get(name), "train", None) for name in names} \
            if cache_folder() is not None else {}
        jobs = [(self.trainings, name, fn) for name, fn in train.items() if fn is not None]
        jobs += [(self.identifications, name, identification_studies.get(name).run) for name in identification_names]
        jobs = [(where, name, fn) for where, name, fn in jobs if _pickles(fn)]
        if not jobs:
            return
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=min(2, len(jobs)))
        for where, name, fn in jobs:
            where[name] = self.pool.submit(_timed, fn)

    def seconds(self) -> dict[str, float]:
        """What each finished job took on its worker (``"NAME (training)"`` for a training)."""
        done = {f"{name} (training)": future for name, future in self.trainings.items()}
        done.update(self.identifications)
        return {label: round(future.result()[1], 1) for label, future in done.items()
                if future.done() and not future.cancelled() and future.exception() is None}

    def close(self, error: bool = False) -> None:
        """Wait for the workers to end (with ``error``: end them now)."""
        if self.pool is not None:
            _stop_pool(self.pool) if error else self.pool.shutdown(wait=True)


def _timings(manifest: _Manifest, background: _Background, total: float) -> str:
    """Record where the run's time went in the manifest (``"seconds"``) and say it in one line."""
    data = manifest.data
    phases = {kind: round(sum(e.get("seconds", 0.0) for e in data[kind]), 1)
              for kind in ("experiments", "studies", "identifications", "benchmarks")}
    workers = background.seconds()
    data["seconds"] = {"total": round(total, 1), **phases, "on_workers": workers}
    line = f"time: {total:.0f} s in all; " + ", ".join(f"{kind} {s:.0f} s" for kind, s in phases.items())
    if workers:
        line += "; meanwhile on worker processes: " + ", ".join(f"{k} {s:.0f} s" for k, s in workers.items())
    return line


def _default_workers() -> int | None:
    """``reproduce``'s worker processes without ``--workers``: the cores this process may use, at most
    2 (None on one core: run here)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(2, cores) if cores > 1 else None


def _reproduce(args: argparse.Namespace) -> int:
    names = experiments.names()
    study_names = [name for name in studies.names() if args.full or not studies.get(name).full_only]
    if not (args.workers or args.scheduler):  # the studies use the machine's cores (at most 2) by default
        args.workers = _default_workers()
    out = _writable_out(args.out)
    _need_distributed(args)
    for name in _previous_files(out):
        _remove_written(out, name)
    remove_stale_temporaries(out)  # a killed run (SIGKILL) could not remove its hidden temporary files
    size = "full" if args.full else "reduced"
    n_seeds = args.seeds or (robustness.FULL if args.full else robustness.REDUCED).seeds
    manifest = _Manifest(out, names, args.seed, study_names, size, list(range(args.seed, args.seed + n_seeds)),
                         identification_studies.names())
    started = time.perf_counter()
    background = _Background(args, names, identification_studies.names())
    try:
        runs = _ExperimentRuns(manifest, args.seed, background)
        runs.run_ready()  # every experiment whose model does not train on a worker
        failed_studies = _run_studies(manifest, args, runs.run_ready) if study_names else []
        runs.run_ready(wait=True)
        results, failed = runs.outcome()
        _write_tables(manifest, results)
        failed_studies += _run_identifications(manifest, background)
        failed_studies += _run_benchmark_suite(manifest, args)
    except BaseException as err:
        background.close(error=True)
        try:
            manifest.finish(complete=False)
        except OSError:
            if not _no_room(err):  # a full disk: report the file that did not fit, not the manifest after it
                raise
        raise
    background.close()
    timings = _timings(manifest, background, time.perf_counter() - started)
    manifest.finish(complete=not failed and not failed_studies)
    print(timings)
    print(f"wrote {out / 'summary.csv'}, {out / 'summary.md'} and {out / MANIFEST}")
    if failed:
        print(f"mfpc-casadi: error: {len(failed)} of {len(names)} experiments failed: {', '.join(failed)}",
              file=sys.stderr)
    if failed_studies:
        suite = [e for e in manifest.data["benchmarks"] if e["status"] != "skipped"]
        n_studies = len(study_names) + len(identification_studies.names()) + len(suite)
        print(f"mfpc-casadi: error: {len(failed_studies)} of {n_studies} studies failed: "
              f"{', '.join(failed_studies)}", file=sys.stderr)
    return 1 if failed or failed_studies else 0


# --------------------------------------------------------------------------------- codegen

def _codegen_name(experiment: str) -> str:
    """The default C prefix of ``experiment``: its name with the characters C refuses as ``_``."""
    return "".join(c if c.isascii() and (c.isalnum() or c == "_") else "_" for c in experiment)


def _state_size(generated) -> str:
    """``sizeof(NAME_state)`` as printed, measured by compiling the generated code (a phrase
    saying why not without a compiler: the files are still useful, the size is this machine's)."""
    import ctypes

    from mfpc_casadi.codegen.compiled import build_library
    from mfpc_casadi.core.compiler import CompilerError

    try:
        library = ctypes.CDLL(build_library(generated))
    except CompilerError as err:
        return f"not measured ({str(err).splitlines()[0]})"
    size = getattr(library, f"{generated.name}_state_size")
    size.restype = ctypes.c_ulong
    return f"{int(size())} bytes (sizeof on this machine)"


def _codegen(args: argparse.Namespace) -> int:
    from mfpc_casadi.codegen import CodegenError, generate_c, scenario_setup
    from mfpc_casadi.codegen.generate import describe
    from mfpc_casadi.controllers.heol import HEOL

    if args.experiment in studies.names() or args.experiment in identification_studies.names():
        raise UsageError(f"{args.experiment} is a study, not an experiment: codegen takes an experiment with an "
                         f"iP, MFPC or HEOL controller, e.g. two_tanks-mfpc (see mfpc-casadi list)")
    name = args.name if args.name is not None else _codegen_name(args.experiment)
    exp = experiments.get(args.experiment)
    model, controller, scenario = exp.build()
    setup = scenario_setup(model, scenario)
    # HEOL's nominal trajectory is tabulated along the experiment's schedule, for its whole run
    duration = scenario.duration if isinstance(controller, HEOL) else None
    try:  # every refusal before anything is written
        describe(controller, setup, name, args.precision, duration=duration)
    except CodegenError as err:
        raise UsageError(f"codegen {exp.name}: {err}") from None
    out = _writable_out(args.out)
    # generated aside, then renamed into --out: no half-written file is ever left there
    with tempfile.TemporaryDirectory(dir=out, prefix=".mfpc-casadi-codegen-") as scratch:
        scratch_gen = generate_c(controller, setup, scratch, name, args.precision, duration=duration)
        paths = []
        for written in (scratch_gen.header, scratch_gen.source, scratch_gen.manifest):
            paths.append(out / os.path.basename(written))
            os.replace(written, paths[-1])
    generated = replace(scratch_gen, directory=str(out))
    loops = ", ".join(f"{lp.output}<-{lp.input}" for lp in generated.loops)
    print(f"{exp.name}: wrote {', '.join(str(p) for p in paths)}")
    print(f"{name}_state: {_state_size(generated)}; {generated.kind} (update {generated.update!r}), "
          f"loops {loops}, {generated.precision}")
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    """``benchmark``: :func:`mfpc_casadi.benchmarks.run_benchmarks` and its files; prints the leaderboard."""
    from mfpc_casadi.benchmarks.suite import SuiteError, run_benchmarks

    _need_distributed(args)
    if not (args.workers or args.scheduler):  # like reproduce: the machine's cores (at most 2) by default
        args.workers = _default_workers()
    out = _writable_out(args.out)
    seeds = None if args.seeds is None else list(range(args.seeds))
    with _executor(args) as executor:
        try:
            board = run_benchmarks(list(args.plants) if args.plants else None, size="full" if args.full else "quick",
                                   families=list(args.families) if args.families else None, budget=args.budget,
                                   seeds=seeds, executor=executor, store=args.store, out=out)
        except SuiteError as err:
            raise UsageError(str(err)) from None
    shown = board.table[["plant", "controller", "rank", "iae_median", "iae_worst", "diverged", "failed", "reason"]]
    print(markdown_table(shown.to_dict("records")), end="")
    print(f"leaderboard, figures: {out} ({board.seconds:.0f} s)")
    return 0


_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "list": _list, "run": _run, "compare": _compare, "reproduce": _reproduce, "codegen": _codegen,
    "benchmark": _benchmark}


def _silence_stdout() -> None:
    """After EPIPE, point stdout at devnull so the interpreter's last flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor (e.g. captured in tests)
        pass


#: Write errors that say the storage is full: one line naming the file, no traceback.
_NO_ROOM = frozenset(getattr(errno, name) for name in ("ENOSPC", "EDQUOT", "EFBIG") if hasattr(errno, name))


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 bad names or options or a full disk, 130 Ctrl-C,
    1 other failures)."""
    try:
        args = _parser().parse_args(argv)  # inside the try: Ctrl-C while parsing is an interruption too
        code = _COMMANDS[args.command](args)
        sys.stdout.flush()  # inside the try: a closed pipe must fail here, not at exit
        return code
    except KeyboardInterrupt as err:
        return _interrupted(getattr(err, "hint", None))
    except BrokenPipeError:  # the reader went away (`| head`): stop quietly, see "Note on SIGPIPE"
        _silence_stdout()
        return 1
    except (experiments.UnknownExperimentError, UsageError) as err:
        print(f"mfpc-casadi: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if not _no_room(err):
            raise
        where = f" {err.filename}" if err.filename else ""
        print(f"mfpc-casadi: cannot write{where}: {err.strerror or os.strerror(err.errno)}", file=sys.stderr)
        return 2


def _interrupted(hint: str | None = None) -> int:
    """Print the one line of a Ctrl-C and return its exit code, 130."""
    print("mfpc-casadi: interrupted" + (f" ({hint})" if hint else ""), file=sys.stderr)
    return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
