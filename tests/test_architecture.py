"""Measures of the house that anyone can rerun: no module imports back into one that imports it."""

from __future__ import annotations

import ast
import re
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


#: The per-kind registration hooks of the earlier API, replaced by ``roboicl_register(registrar)``.
DEPRECATED_HOOKS = ("roboicl_register_embodiments", "roboicl_register_tasks", "roboicl_register_models",
                    "roboicl_register_memory_selectors", "roboicl_register_gates", "roboicl_register_demo_sources")


def _plugin_api() -> dict[str, object]:
    from roboicl_core import contracts, hookspecs

    api = {name: fn for name, fn in vars(hookspecs).items() if name.startswith("roboicl_")}
    api.update({f"Registrar.{name}": fn for name, fn in vars(contracts.Registrar).items()
                if callable(fn) and not name.startswith("_")})
    return api


def test_every_hook_and_registrar_method_is_annotated_without_any():
    import inspect

    api = _plugin_api()
    assert {"roboicl_register", "Registrar.embodiment", "Registrar.task", "Registrar.demo_source"} <= set(api)
    for name, fn in api.items():
        annotations = inspect.get_annotations(fn)  # strings: the modules use postponed annotations
        parameters = set(inspect.signature(fn).parameters) - {"self"}
        assert parameters | {"return"} == set(annotations), f"{name} leaves a parameter or its return unannotated"
        assert not [a for a in annotations.values() if re.search(r"\bAny\b", str(a))], f"{name} is typed with Any"
    for kind in ("embodiment", "model", "memory", "gate", "demo_source"):  # each factory names what it builds
        factory = inspect.get_annotations(api[f"Registrar.{kind}"])["factory"]
        assert re.fullmatch(r"Callable\[\.\.\., (Embodiment|ModelBackend|MemorySelector|Gate|DemoSource)\]", factory)


def test_no_deprecated_registration_hook_comes_back():
    pattern = re.compile(r"\b(" + "|".join(DEPRECATED_HOOKS) + r")\b")
    here = Path(__file__).resolve()
    places = [p for top in ("src", "examples", "docs", "tests", "benchmarks") for p in (REPO / top).rglob("*")
              if p.suffix in {".py", ".md", ".yaml", ".toml"} and p.resolve() != here]
    found = [f"{p.relative_to(REPO)}:{m.group(0)}" for p in places for m in pattern.finditer(p.read_text())]
    assert found == []
    assert not set(DEPRECATED_HOOKS) & set(_plugin_api())
