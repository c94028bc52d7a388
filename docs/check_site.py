"""Check the built documentation site as a reader would meet it; exit 1 with one line per problem.

``python docs/check_site.py [docs/_build/html]`` (CI's docs job runs it after the ``-W`` build):

- every name of ``mfpc_casadi.__all__`` has an API entry: an element ``id="mfpc_casadi.<sub>.<Name>"``
  in a page under ``api/``;
- every notebook page shows its figures: the page of each executed notebook (myst-nb writes them
  to ``jupyter_execute/`` next to the HTML folder) holds as many images in its cell outputs as the
  notebook has image outputs, at least one for a notebook file (``.ipynb``), and no error output;
- every gallery example page (``auto_examples/**/plot_*.html``) has its figure;
- no internal link is broken: every local ``href`` (and image ``src``) names a built file, and its
  ``#anchor`` an ``id`` of that file.

Sphinx's ``-W`` build already fails on an unresolved cross-reference; this checks what only the
HTML shows (a page that lost its figures, a link written by hand, a theme's navigation).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

#: HTML elements that have no end tag (they are never an ancestor of anything).
VOID = frozenset({"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "param", "source",
                  "track", "wbr"})
#: The output types of a notebook cell that carry an image.
IMAGE_MIMES = ("image/png", "image/jpeg", "image/svg+xml", "image/gif")


@dataclass
class Page:
    """What the check needs of one HTML file."""

    ids: set[str] = field(default_factory=set)
    links: list[str] = field(default_factory=list)  # local hrefs and image srcs, as written
    output_images: int = 0  # images inside a notebook cell's output
    gallery_images: int = 0  # sphinx-gallery's figures
    error_outputs: int = 0  # a cell output that is a traceback


class _Reader(HTMLParser):
    """Collects a :class:`Page`; tracks which open elements are notebook cell outputs."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.page = Page()
        self._open: list[tuple[str, bool]] = []  # (tag, is a cell output)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        classes = a.get("class", "").split()
        if "id" in a:
            self.page.ids.add(a["id"])
        if tag == "a" and "name" in a:
            self.page.ids.add(a["name"])
        if tag == "a" and "href" in a:
            self.page.links.append(a["href"])
        in_output = any(out for _, out in self._open)
        if tag == "img":
            self.page.links.append(a.get("src", ""))
            self.page.output_images += in_output
            self.page.gallery_images += any(c.startswith("sphx-glr-") and c.endswith("-img") for c in classes)
        if tag == "div" and ("traceback" in classes or "output_error" in classes) and in_output:
            self.page.error_outputs += 1
        if tag not in VOID:
            self._open.append((tag, "cell_output" in classes))

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self._open.pop()

    def handle_endtag(self, tag: str) -> None:
        # close up to the matching element (tolerates an element left open, as browsers do)
        for i in range(len(self._open) - 1, -1, -1):
            if self._open[i][0] == tag:
                del self._open[i:]
                return


def read_page(path: Path) -> Page:
    """Parse one HTML file."""
    reader = _Reader()
    reader.feed(path.read_text(encoding="utf-8", errors="replace"))
    reader.close()
    return reader.page


def is_local(link: str) -> bool:
    """Whether ``link`` points inside the site (no scheme, no host)."""
    parts = urlsplit(link)
    return not (parts.scheme or parts.netloc) and bool(link.strip())


def broken_links(site: Path, pages: dict[Path, Page]) -> list[str]:
    """Every local link whose file is not built, or whose ``#anchor`` is no id of that file."""
    problems = []
    for path, page in pages.items():
        for link in page.links:
            if not is_local(link):
                continue
            parts = urlsplit(link)
            target = (path.parent / unquote(parts.path)).resolve() if parts.path else path
            if target.is_dir():
                target = target / "index.html"
            where = f"{path.relative_to(site)}: link {link!r}"
            if not target.is_file():
                problems.append(f"{where}: no file {target.relative_to(site) if target.is_relative_to(site) else target}")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else read_page(target).ids
                if unquote(parts.fragment) not in ids:
                    problems.append(f"{where}: no id {unquote(parts.fragment)!r} in {target.relative_to(site)}")
    return problems


def missing_api_entries(site: Path, pages: dict[Path, Page], names: Iterable[str]) -> list[str]:
    """The names without an element ``id="mfpc_casadi.<sub>.<name>"`` in a page under ``api/``."""
    api = site / "api"
    documented = {i.split(".")[2] for path, page in pages.items() if path.is_relative_to(api) for i in page.ids
                  if i.startswith("mfpc_casadi.") and i.count(".") == 2}
    return [f"mfpc_casadi.{name}: no API entry (id 'mfpc_casadi.<subpackage>.{name}' under api/)"
            for name in names if name not in documented]


def notebook_outputs(notebook: Path) -> tuple[int, int]:
    """The number of image outputs and of error outputs of an executed notebook (of the outputs
    its page shows: a cell tagged ``remove-output`` or ``remove-cell`` shows none)."""
    cells = json.loads(notebook.read_text(encoding="utf-8")).get("cells", [])
    shown = [c for c in cells if not {"remove-output", "remove-cell"} & set(c.get("metadata", {}).get("tags", []))]
    outputs = [out for cell in shown for out in cell.get("outputs", [])]
    images = sum(any(m in out.get("data", {}) for m in IMAGE_MIMES) for out in outputs)
    errors = sum(out.get("output_type") == "error" for out in outputs)
    return images, errors


def notebook_problems(site: Path, pages: dict[Path, Page], executed: Path) -> list[str]:
    """Every notebook page whose figures are not all on it, or that shows an error; every notebook
    file (``_sources/<doc>.ipynb.txt``) that was not executed."""
    problems = []
    done = {nb.relative_to(executed).with_suffix(""): nb for nb in executed.rglob("*.ipynb")} if executed.is_dir() else {}
    sources = site / "_sources"
    notebook_files = {s.relative_to(sources).with_suffix("").with_suffix("")
                      for s in sources.rglob("*.ipynb.txt")} if sources.is_dir() else set()
    for doc in sorted(notebook_files - set(done)):
        problems.append(f"{doc}.html: notebook not executed (nothing in {executed.name}/)")
    for doc, notebook in sorted(done.items()):
        html = site / doc.with_suffix(".html")
        if html not in pages:
            problems.append(f"{doc}: executed notebook without a page {doc}.html")
            continue
        images, errors = notebook_outputs(notebook)
        shown = pages[html].output_images
        if doc in notebook_files and images == 0:
            problems.append(f"{doc}.html: the notebook has no figure (no image output)")
        if shown != images:
            problems.append(f"{doc}.html: {shown} images in the cell outputs, the notebook has {images}")
        if errors or pages[html].error_outputs:
            problems.append(f"{doc}.html: an error output ({max(errors, pages[html].error_outputs)})")
    return problems


def gallery_problems(site: Path, pages: dict[Path, Page]) -> list[str]:
    """Every gallery example page without its figure."""
    gallery = site / "auto_examples"
    return [f"{path.relative_to(site)}: gallery example without a figure" for path, page in sorted(pages.items())
            if path.is_relative_to(gallery) and path.name.startswith("plot_") and page.gallery_images == 0]


def check(site: Path, names: Iterable[str], executed: Path | None = None) -> list[str]:
    """Every problem of the site built in ``site`` (the HTML folder), one line each.

    Parameters
    ----------
    site : pathlib.Path
        The HTML build folder (``docs/_build/html``).
    names : iterable of str
        The names that must have an API entry (``mfpc_casadi.__all__``).
    executed : pathlib.Path, optional
        myst-nb's executed notebooks (default: ``jupyter_execute`` next to ``site``).
    """
    site = site.resolve()
    executed = (site.parent / "jupyter_execute") if executed is None else executed.resolve()
    if not (site / "index.html").is_file():
        return [f"{site}: no index.html (build the site first)"]
    pages = {path: read_page(path) for path in sorted(site.rglob("*.html"))}
    return (missing_api_entries(site, pages, names) + notebook_problems(site, pages, executed)
            + gallery_problems(site, pages) + broken_links(site, pages))


def main(argv: list[str] | None = None) -> int:
    """Check the site; print each problem and return 1 if there is one."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("site", nargs="?", default="docs/_build/html", type=Path, help="the HTML build folder")
    args = parser.parse_args(argv)
    import mfpc_casadi

    problems = check(args.site, mfpc_casadi.__all__)
    for line in problems:
        print(line)
    n_pages = sum(1 for _ in args.site.rglob("*.html"))
    print(f"check_site: {len(problems)} problem(s) in {n_pages} pages of {args.site}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
