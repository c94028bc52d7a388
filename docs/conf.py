"""Sphinx configuration of the mfpc_casadi documentation site.

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (from the repository
root, after ``pip install -e ".[docs]"``). The API reference and the glossary are generated from
the package at every build (``generate_api_pages``, ``generate_glossary``), so they cannot go
stale; the notebooks are executed by myst-nb (cached in ``docs/_build/.jupyter_cache``) and the
gallery scripts (``examples/plot_*.py``) by sphinx-gallery.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import pkgutil
import re
from pathlib import Path

import mfpc_casadi

HERE = Path(__file__).resolve().parent

project = "mfpc_casadi"
author = "the mfpc_casadi developers"
copyright = "2026, the mfpc_casadi developers"
release = mfpc_casadi.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
    "sphinx_gallery.gen_gallery",
    "sphinx_design",
    "sphinx_copybutton",
]

exclude_patterns = ["_build", "**.ipynb_checkpoints", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.md5", "auto_examples/*.json",
                    "paper/_generated", "studies/_generated", "studies/data"]  # included by their pages
templates_path = ["_templates"]
html_static_path = ["_static"]

# ------------------------------------------------------------------ theme
html_theme = "pydata_sphinx_theme"
html_title = f"mfpc_casadi {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 7,
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_css_files = ["mfpc.css"]
html_context = {"default_mode": "light"}

# ------------------------------------------------------------------ API reference
autosummary_generate = True
autodoc_typehints = "none"  # the numpydoc sections carry the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# every cross-reference must resolve; the external libraries' names are not in this site
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|casadi|ca|pandas|pd|matplotlib|scipy|control|dask|distributed|optuna|tqdm|pyarrow|"
               r"concurrent|pathlib|os|typing|collections|dataclasses|enum|abc|warnings|ctypes)(\..*)?"),
    (r"py:.*", r"(int|float|str|bool|bytes|dict|list|tuple|set|callable|object|type|None|Exception|"
               r"ValueError|RuntimeError|UserWarning|KeyError|TypeError|Path|Mapping|Sequence|Callable|"
               r"Iterable|Any|array_like|optional)"),
]

# ------------------------------------------------------------------ notebooks (myst-nb)
# docs/notebooks is a committed symlink to ../notebooks: the notebooks stay where the tests run
# them, a fresh clone builds them without a copy step, and the pages' links to the .ipynb work.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
nb_execution_mode = "cache"
nb_execution_cache_path = str(HERE / "_build" / ".jupyter_cache")
# The limit on each cell's run (myst-nb passes it to nbclient); each notebook sets its own in its
# metadata (mystnb.execution_timeout: a few times its measured run, a cold fit cache included).
nb_execution_timeout = 300
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True

# ------------------------------------------------------------------ gallery (sphinx-gallery)
# examples/chemostat_study.py is a study file for `mfpc-casadi compare`, examples/embedded/ C code:
# only plot_*.py are gallery scripts, each kept to a few seconds (the whole gallery under 3 min).
sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"plot_",
    "ignore_pattern": r"(chemostat_study|__init__)\.py|embedded",
    "abort_on_example_error": True,
    "remove_config_comments": True,
    "download_all_examples": False,
    "show_signature": False,
    "within_subsection_order": "FileNameSortKey",  # plot_01_... to plot_08_...
}

# ------------------------------------------------------------------ pages made from runs
# "Reproducing the paper" runs every experiment (again only when the package changed) and "What
# the studies say" draws the committed study data: docs/generated_pages.py (loaded by path).
def _generated_pages():
    spec = importlib.util.spec_from_file_location("generated_pages", HERE / "generated_pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_PAGES = _generated_pages()
_PAGES.write_paper(HERE / "paper" / "_generated")
_PAGES.write_studies(HERE / "studies" / "data", HERE / "studies" / "_generated")
_PAGES.write_learned_table(HERE / "paper" / "_generated", HERE / "studies" / "_generated")
_PAGES.write_identification(HERE / "studies" / "_generated")

# The notebooks' kernels inherit this environment and must draw inline: an MPLBACKEND=Agg (as the
# tests set it) would leave their pages without figures. This process chose its backend already.
os.environ.pop("MPLBACKEND", None)

# ------------------------------------------------------------------ generated pages
SUBPACKAGES = ("core", "model_free", "flatness", "optimal_control", "controllers", "design", "engine",
               "learning", "plants", "comparison", "codegen")


def module_names(package) -> list[str]:
    """The public modules of a subpackage, in name order."""
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))


def own_public_names(module) -> list[str]:
    """Public functions and classes defined in ``module`` itself (not imported)."""
    names = []
    for name, value in vars(module).items():
        if name.startswith("_") or inspect.ismodule(value):
            continue
        if getattr(value, "__module__", None) == module.__name__ and (inspect.isclass(value) or inspect.isfunction(value)):
            names.append(name)
    return sorted(names)


def own_constants(module) -> list[str]:
    """The module's public constants: UPPER_CASE names assigned at its top level."""
    source = inspect.getsource(module)
    return sorted(name for name in vars(module) if re.fullmatch(r"[A-Z][A-Z0-9_]*", name)
                  and re.search(rf"^{name}\s*(:[^=]+)?=", source, re.MULTILINE))


def subpackage_page(name: str) -> str:
    """``api/<name>.rst``: the subpackage's docstring, its public names (one page each) and its modules."""
    package = importlib.import_module(f"mfpc_casadi.{name}")
    title = f"mfpc_casadi.{name}"
    lines = [title, "=" * len(title), "", f".. automodule:: mfpc_casadi.{name}", "   :no-members:", "",
             f".. currentmodule:: mfpc_casadi.{name}", "", "Public names", "------------", "",
             ".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
    lines += [f"   {n}" for n in package.__all__]
    modules = [m for m in module_names(package) if m not in package.__all__]  # an exported module has its page
    lines += ["", "Modules", "-------", "", ".. toctree::", "   :maxdepth: 1", ""]
    lines += [f"   modules/mfpc_casadi.{name}.{m}" for m in modules]
    return "\n".join(lines) + "\n"


def module_page(sub: str, name: str) -> str:
    """``api/modules/<module>.rst``: the module's docstring (the maths lives there), and the module's
    own public names that its subpackage does not export (the exported ones have their page)."""
    full = f"mfpc_casadi.{sub}.{name}"
    module = importlib.import_module(full)
    exported = set(importlib.import_module(f"mfpc_casadi.{sub}").__all__)
    own = own_public_names(module)
    title = f"{full}"
    lines = [title, "=" * len(title), "", f".. automodule:: {full}", "   :no-members:"]
    if name in exported:  # the subpackage exports a function of the module's name (plants.cstr): that is the target
        lines.append("   :no-index:")
    lines.append("")
    shown = [n for n in own if n in exported]
    if shown:
        lines += ["Exported by :mod:`mfpc_casadi.%s`: " % sub + ", ".join(f":obj:`~mfpc_casadi.{sub}.{n}`" for n in shown), ""]
    rest = [n for n in own + own_constants(module) if n not in exported]
    if rest:
        lines += ["Also in this module", "-------------------", ""]
        for n in rest:
            value = getattr(module, n)
            kind = "autoclass" if inspect.isclass(value) else "autofunction" if callable(value) else "autodata"
            options = {"autoclass": ["   :members:"], "autofunction": [],
                       "autodata": ["   :no-value:"] if len(repr(value)) > 80 else []}[kind]
            lines += [f".. {kind}:: {full}.{n}"] + options + [""]
    return "\n".join(lines) + "\n"


def generate_api_pages() -> None:
    """Write the API pages (only those that changed: Sphinx rebuilds what changed)."""
    (HERE / "api" / "modules").mkdir(parents=True, exist_ok=True)
    for sub in SUBPACKAGES:
        _write(HERE / "api" / f"{sub}.rst", subpackage_page(sub))
        package = importlib.import_module(f"mfpc_casadi.{sub}")
        for name in (m for m in module_names(package) if m not in package.__all__):
            _write(HERE / "api" / "modules" / f"mfpc_casadi.{sub}.{name}.rst", module_page(sub, name))


def _write(path: Path, text: str) -> None:
    """Write ``text`` atomically, only if it changed."""
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)


# written when this file is read, before autosummary looks for the pages' stubs
generate_api_pages()


# ------------------------------------------------------------------ cross-references
def _candidates(target: str, objects) -> list[str]:
    """Where a name a docstring gives by its module path (``mfpc_casadi.engine.batch.simulate_batch``),
    its front-door path (``mfpc_casadi.Plant``) or a short path (``Plant.linearize``) is documented."""
    parts = target.split(".")
    found = []
    if parts[0] == "mfpc_casadi" and len(parts) >= 3:
        found += [".".join(parts[:2] + parts[i:]) for i in range(3, len(parts))]  # drop the module
    if parts[0] == "mfpc_casadi" and len(parts) >= 2:
        rest = ".".join(parts[1:])
        found += [n for n in objects if n.count(".") >= 2 and n.split(".", 2)[2] == rest]  # the front door
    suffix = "." + target
    short = [n for n in objects if n.endswith(suffix)]
    if len(short) == 1:
        found += short
    return [n for n in found if n in objects]


def resolve_moved(app, env, node, contnode):
    """A ``missing-reference`` handler: retarget a Python reference to where the name is documented."""
    if node.get("refdomain") != "py":
        return None
    domain = env.get_domain("py")
    for candidate in _candidates(node["reftarget"], domain.objects):
        ref = domain.resolve_any_xref(env, node["refdoc"], app.builder, candidate, node, contnode)
        if ref:
            return ref[0][1]
    return None


def setup(app):
    app.connect("missing-reference", resolve_moved)
