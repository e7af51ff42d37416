"""Measures of the house that anyone can rerun: no module imports back into one that imports it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = sorted(str(p.parent.relative_to(REPO)) for p in (REPO / "src").glob("roboicl_*/**/__init__.py")
                  if "roboicl_conf" not in p.parts)


def _cycles(package: Path) -> set[tuple[str, ...]]:
    """Import cycles among a package's modules, counting imports inside functions too."""
    modules = {p.stem: p for p in package.glob("*.py")}
    edges: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                targets = [(node.module or "").split(".")[0]] + ([a.name for a in node.names] if not node.module else [])
                edges[name] |= {t for t in targets if t in modules and t != name}
    found: set[tuple[str, ...]] = set()

    def walk(node: str, path: list[str]) -> None:
        for nxt in sorted(edges[node]):
            if nxt in path:
                cycle = path[path.index(nxt):]
                i = cycle.index(min(cycle))
                found.add(tuple(cycle[i:] + cycle[:i]))
            elif len(path) < len(modules):
                walk(nxt, [*path, nxt])

    for start in modules:
        walk(start, [start])
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circles(package):
    assert _cycles(REPO / package) == set()
