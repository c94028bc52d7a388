"""docs/check_site.py on small sites written here: what it accepts and each problem it reports."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import mfpc_casadi
from docs import check_site

HEAD = "<!DOCTYPE html><html><head><meta charset='utf-8'><link rel='stylesheet' href='{css}'></head><body>"


def write(path: Path, body: str, css: str = "_static/x.css") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(HEAD.format(css=css) + body + "</body></html>")


def notebook(path: Path, outputs: list[dict], hidden: list[dict] = ()) -> None:
    """An executed notebook: a cell with ``outputs``, and one tagged ``remove-output`` with ``hidden``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    cells = [{"cell_type": "code", "source": "plot()", "metadata": {}, "outputs": outputs},
             {"cell_type": "code", "source": "plot()", "metadata": {"tags": ["remove-output"]}, "outputs": list(hidden)}]
    path.write_text(json.dumps({"cells": cells}))


PNG = {"output_type": "display_data", "data": {"image/png": "iVBOR", "text/plain": "<Figure>"}}


def good_site(root: Path, names: list[str]) -> Path:
    """A site with an API page, an executed notebook, a gallery page and links between them."""
    site = root / "html"
    (site / "_static").mkdir(parents=True)
    (site / "_static" / "x.css").write_text("")
    (site / "_images").mkdir()
    (site / "_images" / "fig.png").write_bytes(b"png")
    write(site / "index.html", "<a href='#top' id='top'>top</a> <a href='api/core.html#mfpc_casadi.core.Plant'>Plant</a>"
                               " <a href='notebooks/nb.html'>nb</a> <a href='https://example.org/x.html'>out</a>"
                               " <a href='auto_examples/'>gallery</a> <a href='mailto:a@b.c'>mail</a>")
    write(site / "api" / "core.html", "".join(f"<dt id='mfpc_casadi.core.{n}'>{n}</dt>" for n in names)
          + "<dt id='mfpc_casadi.core.plant'>a module</dt>", css="../_static/x.css")
    write(site / "notebooks" / "nb.html", "<div class='cell docutils container'><div class='cell_output docutils "
                                          "container'><img alt='f' src='../_images/fig.png' /></div></div>",
          css="../_static/x.css")
    (site / "_sources" / "notebooks").mkdir(parents=True)
    (site / "_sources" / "notebooks" / "nb.ipynb.txt").write_text("{}")
    notebook(root / "jupyter_execute" / "notebooks" / "nb.ipynb", [PNG], hidden=[PNG])  # the page shows one
    write(site / "auto_examples" / "index.html", "<a href='plot_x.html#title'>x</a>", css="../_static/x.css")
    write(site / "auto_examples" / "plot_x.html", "<h1 id='title'>x</h1><img class='sphx-glr-single-img' "
                                                  "src='../_images/fig.png'/>", css="../_static/x.css")
    return site


def test_a_whole_site_passes(tmp_path):
    site = good_site(tmp_path, ["Plant", "Scenario"])
    assert check_site.check(site, ["Plant", "Scenario"]) == []


def test_main_checks_the_front_door(tmp_path, capsys):
    site = good_site(tmp_path, list(mfpc_casadi.__all__))
    assert check_site.main([str(site)]) == 0
    (site / "api" / "core.html").write_text("<html><body></body></html>")
    assert check_site.main([str(site)]) == 1
    out = capsys.readouterr().out
    # every name lost its entry, and the front page's link to Plant its anchor
    assert "mfpc_casadi.Plant: no API entry" in out and f"{len(mfpc_casadi.__all__) + 1} problem(s)" in out


def test_a_missing_api_entry(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    assert check_site.check(site, ["Plant", "Scenario"]) == [
        "mfpc_casadi.Scenario: no API entry (id 'mfpc_casadi.<subpackage>.Scenario' under api/)"]


def test_broken_links(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    write(site / "guide.html", "<a href='api/core.html#mfpc_casadi.core.Nope'>x</a> <a href='gone.html'>y</a>"
                               " <a href='#here'>z</a> <img src='_images/none.png'>")
    assert check_site.check(site, ["Plant"]) == [
        "guide.html: link 'api/core.html#mfpc_casadi.core.Nope': no id 'mfpc_casadi.core.Nope' in api/core.html",
        "guide.html: link 'gone.html': no file gone.html",
        "guide.html: link '#here': no id 'here' in guide.html",
        "guide.html: link '_images/none.png': no file _images/none.png",
    ]


def test_a_notebook_page_without_its_figures(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    write(site / "notebooks" / "nb.html", "<div class='cell_output docutils container'><pre>text</pre></div>"
                                          "<img src='../_images/fig.png'>", css="../_static/x.css")  # not an output
    assert check_site.check(site, ["Plant"]) == ["notebooks/nb.html: 0 images in the cell outputs, the notebook has 1"]


def test_a_notebook_with_no_figure_an_error_or_not_executed(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    error = {"output_type": "error", "ename": "ValueError", "evalue": "x", "traceback": []}
    notebook(tmp_path / "jupyter_execute" / "notebooks" / "nb.ipynb", [error])
    write(site / "notebooks" / "nb.html", "<div class='cell_output docutils container'><div class='output traceback'>"
                                          "ValueError</div></div>", css="../_static/x.css")
    (site / "_sources" / "notebooks" / "late.ipynb.txt").write_text("{}")
    write(site / "notebooks" / "late.html", "<p>no outputs</p>", css="../_static/x.css")
    assert check_site.check(site, ["Plant"]) == [
        "notebooks/late.html: notebook not executed (nothing in jupyter_execute/)",
        "notebooks/nb.html: the notebook has no figure (no image output)",
        "notebooks/nb.html: an error output (1)",
    ]


def test_a_text_page_with_code_cells_needs_no_figure(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    notebook(tmp_path / "jupyter_execute" / "guide" / "page.ipynb", [{"output_type": "stream", "text": "1"}])
    write(site / "guide" / "page.html", "<div class='cell_output docutils container'><pre>1</pre></div>",
          css="../_static/x.css")
    assert check_site.check(site, ["Plant"]) == []


def test_a_gallery_page_without_its_figure(tmp_path):
    site = good_site(tmp_path, ["Plant"])
    write(site / "auto_examples" / "plot_y.html", "<h1>y</h1><pre>code</pre>", css="../_static/x.css")
    assert check_site.check(site, ["Plant"]) == ["auto_examples/plot_y.html: gallery example without a figure"]


def test_no_site(tmp_path):
    assert check_site.check(tmp_path, ["Plant"]) == [f"{tmp_path.resolve()}: no index.html (build the site first)"]


@pytest.mark.parametrize("link, local", [("a.html#b", True), ("#b", True), ("https://x.org", False),
                                         ("//cdn.x/y.js", False), ("mailto:a@b", False), ("", False)])
def test_local_links(link, local):
    assert check_site.is_local(link) is local
