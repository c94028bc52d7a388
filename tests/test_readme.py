"""The Python examples of the README and of the guide's pages run as written (so they cannot rot).

A page's ```python blocks run in order in one namespace, as a reader would paste them. The
pages' ``{code-cell}`` blocks are not here: the site's build executes them (myst-nb).
"""

import re
from pathlib import Path

import matplotlib
import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
GUIDE_PAGES = [ROOT / "docs" / "index.md", ROOT / "docs" / "getting_started.md",
               *sorted((ROOT / "docs" / "guide").glob("*.md"))]


def python_blocks(page: Path) -> list[str]:
    """The page's fenced ```python blocks, in order."""
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


def run_blocks(page: Path) -> dict:
    """Run the page's Python blocks in one namespace; the namespace."""
    matplotlib.use("Agg")
    namespace: dict = {}
    for block in python_blocks(page):
        exec(compile(block, str(page), "exec"), namespace)  # noqa: S102 - our own documentation
    return namespace


def test_readme_python_blocks_run():
    assert len(python_blocks(README)) >= 2
    namespace = run_blocks(README)
    assert namespace["res"].metrics().to_dict()["outputs"]["c"]["final_abs_error"] < 1e-3
    assert namespace["flat"].relative_degrees == {"c": 2, "h": 1}


# what a page's comments say its example gives
CHECKS = {
    "docs/guide/learned_models.md": lambda ns: (ns["fit"].values["k1"] == pytest.approx(0.715, abs=1e-3)
                                     and ns["fit"].values["k2"] == pytest.approx(0.400, abs=1e-3)),
    "docs/guide/generated_c.md": lambda ns: bool(abs(ns["c_run"].u - ns["python_run"].u).max() < 1e-12),
    "docs/index.md": lambda ns: ns["res"].status == "ok",
}


@pytest.mark.parametrize("page", [p for p in GUIDE_PAGES if python_blocks(p)],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_guide_python_blocks_run(page):
    namespace = run_blocks(page)
    assert CHECKS.get(str(page.relative_to(ROOT)), lambda ns: True)(namespace)
