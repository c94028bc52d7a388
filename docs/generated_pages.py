"""The pages of the site made from runs: "Reproducing the paper" and the figures of "What the studies say".

:func:`write_paper` runs every experiment of :mod:`mfpc_casadi.reproduce.experiments` once (the
paper's runs, at their full length) and writes each one's figure, its metrics and one Markdown
section per experiment family into ``docs/paper/_generated/`` (gitignored). The runs are kept
under a key of the package's source (every file of ``mfpc_casadi/``) and its version, so a
rebuild reruns them only when the package changed: a page can never show a run of other code.

:func:`write_studies` turns the committed study data (``docs/studies/data/``: the tables of a
run of ``benchmarks/robustness_tables.py``, too long to run at every build) into the medians
tables and figures of ``docs/studies/_generated/``; ``tests/test_docs_studies.py`` fails when
that data no longer matches what the studies would run today.

Both are called by ``conf.py`` at the start of every build.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import re
import time
import warnings
from pathlib import Path

import mfpc_casadi
from mfpc_casadi.core.files import atomic_write_text

PACKAGE = Path(mfpc_casadi.__file__).resolve().parent

#: How the families are ordered on the page: the paper's controllers first, then beyond the paper.
FAMILY_ORDER = ("mfpc", "heol", "nmpc", "lmpc", "pi", "mfpc_order2", "learned")


@functools.lru_cache(maxsize=1)
def source_key() -> str:
    """SHA-256 of the package's version and every file under ``mfpc_casadi/`` (caches excluded)."""
    digest = hashlib.sha256(mfpc_casadi.__version__.encode())
    for path in sorted(PACKAGE.rglob("*")):
        if path.is_file() and "__pycache__" not in path.parts:
            digest.update(str(path.relative_to(PACKAGE)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _plain(text: str) -> str:
    """A docstring as plain Markdown: Sphinx roles become code (the reproduce package has no API pages)."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"``\1``", text)
    return re.sub(r"``([^`]+)``", r"`\1`", text)


def _fmt(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def _metrics_table(metrics: dict) -> str:
    """Outputs (IAE, ISE, max and final error) and inputs (total variation, saturation), as Markdown."""
    lines = ["| | IAE | ISE | max \\|error\\| | final \\|error\\| |", "|---|---|---|---|---|"]
    for name, m in metrics["outputs"].items():
        lines.append(f"| output `{name}` | {_fmt(m['iae'])} | {_fmt(m['ise'])} | {_fmt(m['max_abs_error'])} | "
                     f"{_fmt(m['final_abs_error'])} |")
    lines += ["", "| | min | max | total variation | saturated |", "|---|---|---|---|---|"]
    for name, m in metrics["inputs"].items():
        lines.append(f"| input `{name}` | {_fmt(m['min'])} | {_fmt(m['max'])} | {_fmt(m['total_variation'])} | "
                     f"{100 * m['saturation_fraction']:.1f} % |")
    return "\n".join(lines)


def _run_experiments(names: list[str], out: Path) -> dict:
    """Run each experiment once (seed 0); its figure ``NAME.png`` and metrics ``NAME.json`` in ``out``."""
    import matplotlib.pyplot as plt

    from mfpc_casadi.reproduce import experiments

    timings = {}
    for name in names:
        exp = experiments.get(name)
        started = time.perf_counter()
        with warnings.catch_warnings():  # what a warning says (an unstable loop, a limit cycle) the page shows
            warnings.simplefilter("ignore")
            result = exp.run(seed=0)
        timings[name] = time.perf_counter() - started
        fig = exp.figure(result)
        fig.savefig(out / f"{name}.png", dpi=90)
        plt.close(fig)
        metrics = result.metrics().to_dict()
        if exp.model_info is not None:
            metrics["model"] = exp.model_info()
        (out / f"{name}.json").write_text(json.dumps(metrics, indent=1, default=str))
    return timings


def _family(name: str) -> str:
    from mfpc_casadi.reproduce import experiments

    build = experiments.get(name).build
    return getattr(build, "func", build).__module__.rsplit(".", 1)[-1]  # a partial: its function's module


def _family_section(module: str, names: list[str], out: Path) -> str:
    """One family: the module's docstring (its settings and why), then each experiment's numbers and figure."""
    source = (PACKAGE / "reproduce" / "experiments" / f"{module}.py").read_text()
    doc = ast.get_docstring(ast.parse(source)) or module
    first, _, rest = doc.partition("\n")
    from mfpc_casadi.reproduce import experiments

    parts = [f"## {_plain(first.rstrip('.'))}", "", _plain(rest.strip()), "",
             f"Settings: `mfpc_casadi/reproduce/experiments/{module}.py`.", ""]
    for name in names:
        exp = experiments.get(name)
        metrics = json.loads((out / f"{name}.json").read_text())
        parts += [f"(exp-{name})=", f"### `{name}`", "", _plain(exp.description) + ".", "",
                  f"Status: **{metrics['status']}**. Knows: {metrics['knowledge']}. "
                  f"`mfpc-casadi run {name}`" + ("" if exp.in_comparison else " (not in `compare`)") + ".", ""]
        if "model" in metrics:
            parts += [", ".join(f"{k}: {_fmt(v)}" for k, v in metrics["model"].items()) + ".", ""]
        parts += [_metrics_table(metrics), "", f"![{name}](_generated/{name}.png)", "",
                  f"[The figure at full size](_generated/{name}.png).", ""]
    return "\n".join(parts)


def _overview(names: list[str], out: Path) -> str:
    """One row per experiment: status and each output's IAE and final error."""
    lines = ["| experiment | status | IAE | final \\|error\\| | median step |", "|---|---|---|---|---|"]
    for name in names:
        m = json.loads((out / f"{name}.json").read_text())
        iae = ", ".join(f"{y} {_fmt(v['iae'])}" for y, v in m["outputs"].items())
        final = ", ".join(f"{y} {_fmt(v['final_abs_error'])}" for y, v in m["outputs"].items())
        step = m.get("timing", {}).get("controller_step_median_s")
        step_text = "–" if step is None else f"{step * 1e6:.0f} µs" if step < 1e-3 else f"{step * 1e3:.2f} ms"
        status = m["status"] if len(m["status"]) < 60 else m["status"][:57] + "..."
        lines.append(f"| {{ref}}`{name} <exp-{name}>` | {status} | {iae} | {final} | {step_text} |")
    return "\n".join(lines)


def write_paper(out: Path) -> None:
    """``out/experiments.md`` and every experiment's figure and metrics, rerun when the package changed."""
    from mfpc_casadi.reproduce import experiments

    out.mkdir(parents=True, exist_ok=True)
    key, stamp = source_key(), out / "key.json"
    names = experiments.names()
    known = json.loads(stamp.read_text()) if stamp.exists() else {}
    if known.get("key") != key:
        started = time.perf_counter()
        timings = _run_experiments(names, out)
        known = {"key": key, "version": mfpc_casadi.__version__, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                 "seconds": time.perf_counter() - started, "runs": timings}
        atomic_write_text(stamp, json.dumps(known, indent=1))  # the stamp says the runs are done
    families = {}
    for name in names:
        families.setdefault(_family(name), []).append(name)
    order = sorted(families, key=lambda m: FAMILY_ORDER.index(m) if m in FAMILY_ORDER else len(FAMILY_ORDER))
    text = [f"These {len(names)} runs were made by this build ({known['date']}, mfpc_casadi {known['version']}, "
            f"seed 0, {known['seconds']:.0f} s for all of them); every figure and number below is theirs.", "",
            _overview(names, out), ""]
    text += [_family_section(module, families[module], out) for module in order]
    (out / "experiments.md").write_text("\n".join(text))


def _medians(markdown: str) -> str:
    """The medians part of a study's ``NAME.md`` (what follows it are the long per-grouping summaries)."""
    head, _, rest = markdown.partition("## medians (the README's table)\n")
    return rest.split("\n## by ", 1)[0].replace("### the tunings", "**The tunings**").strip()


def write_studies(data: Path, out: Path) -> None:
    """Each committed study's medians table (``NAME-medians.md``) and its figure (``NAME.png``) in ``out``."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from mfpc_casadi.comparison.runner import Comparison
    from mfpc_casadi.reproduce import studies

    out.mkdir(parents=True, exist_ok=True)
    for table in sorted(data.glob("*.csv")):
        name = table.stem
        if name not in studies.names():
            continue
        study = studies.get(name)
        cmp = Comparison.from_rows(pd.read_csv(table).to_dict("records"), plant_name=study.plant_key)
        fig = study.figure(cmp)
        fig.savefig(out / f"{name}.png", dpi=110)  # a grid of panels: the page links it at full size
        plt.close(fig)
        (out / f"{name}-medians.md").write_text(_medians((data / f"{name}.md").read_text()) + "\n")
    info = run_info(data)
    commands = "; ".join(f"`{c}`" for c in info["commands"])
    (out / "run.md").write_text(
        f"The tables below come from one run of {commands} (mfpc_casadi {info['version']}, commit "
        f"`{info['commit'][:10]}`, {info['started']} to {info['ended']}, {info['wall_minutes']:.0f} min on the "
        f"2-core development machine), committed in `docs/studies/data/` with its record `run.json`; "
        f"the figures are drawn from those tables when the site is built, and "
        f"`tests/test_docs_studies.py` fails when the studies would run other controllers or scenarios "
        f"today.\n")


def write_identification(out: Path) -> None:
    """Run the identification studies (again only when the package changed; their fits are cached
    by the package's own fit cache) and write ``out/identification.md`` and each study's figure."""
    from mfpc_casadi.reproduce import identification

    out.mkdir(parents=True, exist_ok=True)
    key, stamp = source_key(), out / "identification-key.json"
    known = json.loads(stamp.read_text()) if stamp.exists() else {}
    if known.get("key") != key:
        started = time.perf_counter()
        for name in identification.names():
            study = identification.get(name)
            study.save(study.run(), out)
        known = {"key": key, "seconds": time.perf_counter() - started}
        atomic_write_text(stamp, json.dumps(known))
    parts = []
    for name in identification.names():
        report = json.loads((out / f"{name}.json").read_text())
        models = sorted(report["models"], key=lambda m: m["rmse_after_warmup"])
        lines = ["| model | parameters | fit | validation RMSE after warm-up | over all samples |", "|---|---|---|---|---|"]
        lines += [f"| {m['name']}: {m['description']} | {m['parameters']} | {m['training_s']:.1f} s | "
                  f"{m['rmse_after_warmup']:.3f} V | {m['rmse_all']:.3f} V |" for m in models]
        published = report.get("published_rmse", {})
        if published:
            best_name = min(published, key=published.get)
            best, ours = published[best_name], models[0]
            lines += ["", "Published on the same benchmark (not ours): "
                      + ", ".join(f"{k} {v:.3f} V" for k, v in sorted(published.items(), key=lambda kv: kv[1])) + ".",
                      "", f"The smallest error here, {ours['name']}'s {ours['rmse_after_warmup']:.3f} V, is "
                      f"{100 * (1 - ours['rmse_after_warmup'] / best):.0f} % below the best of them ({best_name}, "
                      f"{best:.3f} V); {sum(m['rmse_after_warmup'] < best for m in models)} of our {len(models)} "
                      f"models are below every published figure."]
        parts += [f"`mfpc-casadi run {name}` ({report['validation_samples']} validation samples, the first "
                  f"{report['warmup']} used only to estimate the initial state; run by this build):", "",
                  "\n".join(lines), "", f"![{name}](_generated/{name}.png)", ""]
    (out / "identification.md").write_text("\n".join(parts))


def write_learned_table(paper: Path, out: Path) -> None:
    """``out/learned.md``: the two-tank experiments in ``compare`` (this build's runs), best IAE first,
    with the learned models' data, training time, size and check error (what each controller knows
    is on the paper's page)."""
    from mfpc_casadi.reproduce import experiments

    out.mkdir(parents=True, exist_ok=True)
    runs = [(exp.name, json.loads((paper / f"{exp.name}.json").read_text())) for exp in experiments.for_plant("two_tanks")]
    runs.sort(key=lambda r: r[1]["outputs"]["h2"]["iae"] if r[1]["outputs"]["h2"]["iae"] is not None else float("inf"))
    lines = ["| experiment | IAE h2 | final h2 | data | training | parameters | check RMSE | median step |",
             "|---|---|---|---|---|---|---|---|"]
    for name, m in runs:
        model, h2 = m.get("model", {}), m["outputs"]["h2"]
        step = m["timing"]["controller_step_median_s"]
        data = f"{model['data_samples']:,} samples" if "data_samples" in model else "–"
        training = f"{model['training_s']:.1f} s" if "training_s" in model else "–"
        lines.append(f"| {{ref}}`{name} <exp-{name}>` | {_fmt(h2['iae'])} | {_fmt(h2['final_abs_error'])} | {data} | "
                     f"{training} | {_fmt(model.get('parameters'))} | {_fmt(model.get('check_rmse'))} | "
                     + (f"{step * 1e6:.0f} µs" if step < 1e-3 else f"{step * 1e3:.2f} ms") + " |")
    (out / "learned.md").write_text("\n".join(lines) + "\n")


def run_info(data: Path) -> dict:
    """The committed studies' run record (``data/run.json``: command, dates, version, commit)."""
    return json.loads((data / "run.json").read_text())


__all__ = ["source_key", "write_paper", "write_studies", "write_learned_table", "write_identification", "run_info"]
