"""The README's Python examples run as written (so the quickstart cannot rot)."""

import re
from pathlib import Path

import matplotlib

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_blocks_run():
    matplotlib.use("Agg")
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)  # noqa: S102 - our own documentation
    assert namespace["res"].metrics().to_dict()["outputs"]["c"]["final_abs_error"] < 1e-3
    assert namespace["flat"].relative_degrees == {"c": 2, "h": 1}
