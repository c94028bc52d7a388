"""The package's import graph, read from the source (no import is executed).

``python -m tests.import_graph [PACKAGE_DIR]`` prints its figures: modules, layers, import arrows,
cycles and upward imports (the closing note of a restructure quotes them, before and after).
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

from tests.public_api import LAYERS

PACKAGE = "mfpc_casadi"


@dataclass(frozen=True)
class Arrow:
    """One import: ``source`` imports ``names`` from ``target`` (at line ``line``)."""

    source: str
    target: str
    names: tuple[str, ...]
    line: int


def module_names(root: Path) -> dict[str, Path]:
    """``{dotted module name: file}`` of the package in ``root`` (the folder named ``mfpc_casadi``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _target(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def arrows(root: Path) -> list[Arrow]:
    """Every import of a package module by a package module, at any depth (function-level too)."""
    modules = module_names(root)
    out = []
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                target = _target(name, path.name == "__init__.py", node)
                if not target.startswith(PACKAGE):
                    continue
                for alias in node.names:  # ``from pkg import module`` imports the module
                    sub = f"{target}.{alias.name}"
                    out.append(Arrow(name, sub if sub in modules else target, (alias.name,), node.lineno))
            elif isinstance(node, ast.Import):
                out += [Arrow(name, a.name, (), node.lineno) for a in node.names if a.name.startswith(PACKAGE)]
    return [a for a in out if a.target in modules and a.target != a.source]


def layer(module: str) -> int:
    """The layer of a module: its subpackage's index in :data:`LAYERS`; the top-level modules
    (``cli``, ``__main__``, the package itself) sit above every layer."""
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    return len(LAYERS)


def cycles(edges: list[Arrow]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iteratively)."""
    graph: dict[str, set[str]] = {}
    for a in edges:
        graph.setdefault(a.source, set()).add(a.target)
        graph.setdefault(a.target, set())
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter[0]; counter[0] += 1; stack.append(start); on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        x = stack.pop(); on.discard(x); comp.append(x)
                        if x == v:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = counter[0]; counter[0] += 1; stack.append(w); on.add(w)
                work.append((w, iter(graph[w])))
            elif w in on:
                low[v] = min(low[v], index[w])
    return found


def upward(edges: list[Arrow]) -> list[Arrow]:
    """Imports from a lower layer into a higher one."""
    return [a for a in edges if layer(a.target) > layer(a.source)]


def private(edges: list[Arrow]) -> list[Arrow]:
    """Imports of a private name (``_x``) of another module."""
    return [a for a in edges if any(n.startswith("_") and not n.startswith("__") for n in a.names)]


def figures(root: Path) -> dict[str, int]:
    """The graph's figures: modules, top-level modules, layers, arrows (module pairs), cycles,
    upward imports, private imports across modules."""
    mods, edges = module_names(root), arrows(root)
    top = [m for m in mods if m.count(".") == 1 and not (root / m.split(".")[1]).is_dir()]
    return {"modules": len(mods), "top-level modules": len(top),
            "layers": len({m.split(".")[1] for m in mods if m.count(".") >= 1} & set(LAYERS)),
            "import arrows": len({(a.source, a.target) for a in edges}), "cycles": len(cycles(edges)),
            "upward imports": len(upward(edges)), "private imports": len(private(edges))}


if __name__ == "__main__":
    where = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parents[1] / PACKAGE)
    for key, value in figures(where).items():
        print(f"{key:20s} {value}")
