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
from mfpc_casadi.core.files import atomic_write_text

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
    "sphinx-mathjax-offline",  # MathJax served from the site itself: the maths renders offline too
    "numpydoc",
    "myst_nb",
    "sphinx_gallery.gen_gallery",
    "sphinx_design",
    "sphinx_copybutton",
]

exclude_patterns = ["_build", "**.ipynb_checkpoints", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.md5", "auto_examples/*.json",
                    "paper/_generated", "studies/_generated", "studies/data", "benchmarks/data"]  # included by their pages
templates_path = ["_templates"]
html_static_path = ["_static"]

# ------------------------------------------------------------------ theme
html_theme = "pydata_sphinx_theme"
html_title = f"mfpc_casadi {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 5,  # more would push the search box onto a second line
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_css_files = ["mfpc.css"]
html_context = {"default_mode": "light"}
html_sidebars = {"glossary": [], "changelog": []}  # one page each, nothing to navigate beside them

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
               r"concurrent|pathlib|os|typing|collections|dataclasses|enum|abc|warnings|ctypes|shutil|importlib|functools)(\..*)?"),
    (r"py:.*", r"(int|float|str|bool|bytes|dict|list|tuple|set|callable|object|type|None|Exception|"
               r"ValueError|RuntimeError|UserWarning|KeyError|TypeError|Path|Mapping|Sequence|Callable|"
               r"Iterable|Any|array_like|optional)"),
]

# ------------------------------------------------------------------ fast local mode
# MFPC_DOCS_FAST=1 skips executing the notebooks and the gallery scripts, for writers iterating on
# prose (pages then show no outputs or figures); CI never sets it, so the site it checks is whole.
FAST = os.environ.get("MFPC_DOCS_FAST", "") not in ("", "0")
# unexecuted text notebooks have no kernel to name their cells' language: expected in fast mode only
suppress_warnings = ["myst-nb.lexer"] if FAST else []

# ------------------------------------------------------------------ notebooks (myst-nb)
# docs/notebooks is a committed symlink to ../notebooks: the notebooks stay where the tests run
# them, a fresh clone builds them without a copy step, and the pages' links to the .ipynb work.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
nb_execution_mode = "off" if FAST else "cache"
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
    "plot_gallery": not FAST,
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
               "learning", "plants", "comparison", "codegen", "benchmarks")


def module_names(package) -> list[str]:
    """The public modules of a subpackage, in name order."""
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_"))


def own_public_names(module) -> list[str]:
    """Public functions and classes defined in ``module`` itself (not imported)."""
    names = []
    for name, value in vars(module).items():
        if name.startswith("_") or inspect.ismodule(value):
            continue
        function = inspect.isfunction(inspect.unwrap(value)) if callable(value) else False  # lru_cache'd too
        if getattr(value, "__module__", None) == module.__name__ and (inspect.isclass(value) or function):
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
    lines += [f"   {n}" for n in package.__all__ if not inspect.ismodule(getattr(package, n))]
    lines += ["", "Modules", "-------", "", ".. toctree::", "   :maxdepth: 1", ""]
    lines += [f"   modules/mfpc_casadi.{name}.{m}" for m in module_names(package)]  # an exported module too
    return "\n".join(lines) + "\n"


def module_page(sub: str, name: str) -> str:
    """``api/modules/<module>.rst``: the module's docstring (the maths lives there), and the module's
    own public names that its subpackage does not export (the exported ones have their page)."""
    full = f"mfpc_casadi.{sub}.{name}"
    module = importlib.import_module(full)
    package = importlib.import_module(f"mfpc_casadi.{sub}")
    exported = set(getattr(package, "__all__", ()))  # reproduce exports nothing: its modules are its API
    own = own_public_names(module)
    title = f"{full}"
    lines = [title, "=" * len(title), "", f".. automodule:: {full}", "   :no-members:"]
    if name in exported and not inspect.ismodule(getattr(package, name)):
        # the subpackage exports a function of the module's name (plants.cstr): that is the target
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


def front_door_groups() -> list[tuple[str, list[str]]]:
    """``mfpc_casadi.__all__`` in its groups: each ``# comment`` inside the list in ``__init__.py``
    starts one (the comments are the groups' titles)."""
    source = inspect.getsource(mfpc_casadi)
    block = re.search(r"^__all__ = \[(.*?)^\]", source, re.MULTILINE | re.DOTALL).group(1)
    groups: list[tuple[str, list[str]]] = []
    for line in block.splitlines():
        comment = re.match(r"\s*#\s*(.+)", line)
        if comment:
            groups.append((comment.group(1).strip(), []))
        elif names := re.findall(r"\"(\w+)\"", line):
            if not groups:
                groups.append(("", []))
            groups[-1][1].extend(names)
    listed = [n for _, names in groups for n in names]
    if listed != list(mfpc_casadi.__all__):  # the parse must not drop or invent a name
        raise RuntimeError("docs/conf.py: the groups of mfpc_casadi.__all__ do not match it")
    return groups


def home(name: str) -> str:
    """The subpackage whose ``__all__`` exports the front-door name ``name`` (its page is there)."""
    value = getattr(mfpc_casadi, name)
    for sub in SUBPACKAGES:
        package = importlib.import_module(f"mfpc_casadi.{sub}")
        if name in package.__all__ and getattr(package, name) is value:
            return sub
    raise RuntimeError(f"docs/conf.py: mfpc_casadi.{name} is exported by no documented subpackage")


def index_page() -> str:
    """``api/index.rst``: the package's docstring (the subpackages, lowest layer first), the front
    door (``mfpc_casadi.__all__``, one line each, linked to its page) and the subpackages' pages."""
    title = "API reference"
    lines = [title, "=" * len(title), "", ".. automodule:: mfpc_casadi", "   :no-members:", "",
             ".. currentmodule:: mfpc_casadi", "",
             "The front door", "--------------", "",
             f"``import mfpc_casadi as mc`` gives these {len(mfpc_casadi.__all__)} names "
             "(``mfpc_casadi.__all__``); each is documented in the subpackage that owns it "
             "(``mc.Plant`` is :class:`mfpc_casadi.core.Plant`).", ""]
    for group, names in front_door_groups():
        if group:
            lines += [f".. rubric:: {group[0].upper() + group[1:]}", ""]
        lines += [".. autosummary::", "   :nosignatures:", ""]
        lines += [f"   ~{home(n)}.{n}" for n in names]
        lines.append("")
    lines += [".. toctree::", "   :hidden:", ""]
    lines += [f"   {sub}" for sub in SUBPACKAGES] + ["   reproduce"]
    return "\n".join(lines) + "\n"


def reproduce_modules() -> list[str]:
    """The modules of :mod:`mfpc_casadi.reproduce`, and those of its packages (the experiment
    families of ``experiments``), as dotted names below it."""
    from mfpc_casadi import reproduce

    names = []
    for name in module_names(reproduce):
        names.append(name)
        module = importlib.import_module(f"mfpc_casadi.reproduce.{name}")
        if hasattr(module, "__path__"):
            names += [f"{name}.{m}" for m in module_names(module)]
    return names


def reproduce_page() -> str:
    """``api/reproduce.rst``: what ``mfpc-casadi reproduce`` runs; it has no ``__all__`` (its modules
    are imported on demand), so its page is its docstring and one page per module."""
    title = "mfpc_casadi.reproduce"
    lines = [title, "=" * len(title), "", ".. automodule:: mfpc_casadi.reproduce", "   :no-members:", "",
             "Modules", "-------", "", ".. toctree::", "   :maxdepth: 1", ""]
    lines += [f"   modules/mfpc_casadi.reproduce.{m}" for m in reproduce_modules()]
    return "\n".join(lines) + "\n"


def generate_api_pages() -> None:
    """Write the API pages (only those that changed: Sphinx rebuilds what changed)."""
    (HERE / "api" / "modules").mkdir(parents=True, exist_ok=True)
    _write(HERE / "api" / "index.rst", index_page())
    _write(HERE / "glossary.rst", glossary_page())
    for sub in SUBPACKAGES:
        _write(HERE / "api" / f"{sub}.rst", subpackage_page(sub))
        package = importlib.import_module(f"mfpc_casadi.{sub}")
        for name in module_names(package):
            _write(HERE / "api" / "modules" / f"mfpc_casadi.{sub}.{name}.rst", module_page(sub, name))
    _write(HERE / "api" / "reproduce.rst", reproduce_page())
    for name in reproduce_modules():
        _write(HERE / "api" / "modules" / f"mfpc_casadi.reproduce.{name}.rst", module_page("reproduce", name))


def _escape(text: str) -> str:
    """``text`` as plain reST (a meaning such as ``largest |du/dt|`` or ``u_(k-1)`` is not markup,
    a unit ``-`` is not a bullet)."""
    text = re.sub(r"([\\`*_|])", r"\\\1", text)
    return "\\" + text if text.startswith(("-", "+")) else text


def glossary_page() -> str:
    """``glossary.rst``: the module docstring of :mod:`mfpc_casadi.core.glossary` (its naming
    patterns), its ``GLOSSARY`` (name, meaning, unit) and ``RETIRED`` (old name, the name now)."""
    from mfpc_casadi.core import glossary

    prose = inspect.getdoc(glossary).split("\nExamples\n--------")[0].strip()
    prose = prose.split("\n", 1)[1].strip()  # the first line is the page's title
    lines = ["Glossary", "========", "", ".. currentmodule:: mfpc_casadi.core.glossary", "",
             inspect.getdoc(glossary).split("\n", 1)[0], "", prose, "",
             "Names", "-----", "",
             ".. list-table::", "   :header-rows: 1", "   :widths: 22 58 20", "   :class: mfpc-glossary", "",
             "   * - name", "     - concept", "     - unit"]
    for name, term in glossary.GLOSSARY.items():
        lines += [f"   * - ``{name}``", f"     - {_escape(term.meaning)}", f"     - {_escape(term.unit)}"]
    lines += ["", "Retired names", "-------------", "",
              "A parameter of the API never takes one of these names; each stands for the name on its right.", "",
              ".. list-table::", "   :header-rows: 1", "   :widths: 40 60", "",
              "   * - retired", "     - the name now"]
    for old, now in glossary.RETIRED.items():
        lines += [f"   * - ``{old}``", f"     - ``{now}``"]
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str) -> None:
    """Write ``text`` atomically (the package's own writer), only if it changed: Sphinx rebuilds what changed."""
    if not path.exists() or path.read_text() != text:
        atomic_write_text(path, text)


# written when this file is read, before autosummary looks for the pages' stubs
generate_api_pages()


# ------------------------------------------------------------------ cross-references
def _candidates(target: str, objects) -> list[str]:
    """Where a name a docstring gives by its module path (``mfpc_casadi.engine.batch.simulate_batch``),
    its front-door path (``mfpc_casadi.Plant``) or a short path (``Plant.linearize``) is documented.
    ``objects`` is the Python domain's index; its aliased entries (a class's canonical
    ``mfpc_casadi.core.plant.Plant`` next to ``mfpc_casadi.core.Plant``) are the same place."""
    parts = target.split(".")
    found = []
    if parts[0] == "mfpc_casadi" and len(parts) >= 3:
        found += [".".join(parts[:2] + parts[i:]) for i in range(3, len(parts))]  # drop the module
    if parts[0] == "mfpc_casadi" and len(parts) >= 2:
        rest = ".".join(parts[1:])
        found += [n for n in objects if n.count(".") >= 2 and n.split(".", 2)[2] == rest]  # the front door
    suffix = "." + target
    short = [n for n in objects if n.endswith(suffix)]
    if len({(objects[n].docname, objects[n].node_id) for n in short}) == 1:  # one place, under one or more names
        found += [n for n in short if not objects[n].aliased][:1]
    return [n for n in found if n in objects]


def _documented_attribute(cls: type, name: str) -> bool:
    """Whether ``name`` is documented on the page of ``cls`` without an entry of its own: a field of
    a dataclass, or an item of the class's numpydoc ``Attributes`` or ``Parameters`` section."""
    from numpydoc.docscrape import ClassDoc

    if name in getattr(cls, "__dataclass_fields__", {}):
        return True
    doc = ClassDoc(cls, config={"show_class_members": False})
    return any(name in [n.strip() for n in item.name.split(",")] for section in ("Attributes", "Parameters")
               for item in doc[section])


def _attribute_owner(target: str, node, objects) -> str | None:
    """The documented class whose page documents the attribute ``target`` (``Comparison.reused_runs``,
    or ``reused_runs`` inside the class's own docstrings), or None."""
    owner, _, name = target.rpartition(".")
    if not owner:
        owner = node.get("py:class")
    if not owner:
        return None
    module = node.get("py:module") or ""
    for candidate in [owner, f"{module}.{owner}"]:
        for documented in ([candidate] if candidate in objects else []) + _candidates(candidate, objects):
            if objects[documented].objtype not in ("class", "exception"):
                continue
            path, _, cls_name = documented.rpartition(".")
            cls = getattr(importlib.import_module(path), cls_name)
            if _documented_attribute(cls, name):
                return documented
    return None


def resolve_moved(app, env, node, contnode):
    """A ``missing-reference`` handler: retarget a Python reference to where the name is documented
    (an attribute with no entry of its own: to its class, whose page documents it)."""
    if node.get("refdomain") != "py":
        return None
    domain = env.get_domain("py")
    target = node["reftarget"]
    candidates = _candidates(target, domain.objects)
    if node.get("reftype") in ("attr", "obj") and not candidates:
        owner = _attribute_owner(target, node, domain.objects)
        candidates = [owner] if owner else []
    for candidate in candidates:
        ref = domain.resolve_any_xref(env, node["refdoc"], app.builder, candidate, node, contnode)
        if ref:
            return ref[0][1]
    return None


def setup(app):
    app.connect("missing-reference", resolve_moved)
