"""Measures of the plugin seam, rerunnable: ``python benchmarks/plugin_measures.py``.

Prints what issue 31 asks to be measured: deprecated hooks, ``Any`` in the registrar and the hook
signatures, plugin names and plugin configs in the core, task YAMLs, factories that declare no
options (``**kwargs``: unchecked), the largest module and function, import circles, and the lines
of the third-party example plugins.
"""

from __future__ import annotations

import ast
import inspect
import io
import sys
import tokenize
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

#: Names of the built-in plugins (and the trackers' libraries) that the core should not mention in code.
PLUGIN_NAMES = ("franka", "bimanual", "litellm", "jev", "jev_llm", "scripted", "replay", "mlflow", "wandb")


def _code_mentions(path: Path) -> list[str]:
    """Plugin names in ``path``'s code: names and string literals, not comments or docstrings."""
    tree = ast.parse(path.read_text())
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            words = {w.strip("'\"./:=,") for w in node.value.replace("/", " ").split()}
            found += [f"{path.name}:{node.lineno} {w!r}" for w in words if w in PLUGIN_NAMES]
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        if tok.type == tokenize.NAME and tok.string in PLUGIN_NAMES:
            found.append(f"{path.name}:{tok.start[0]} {tok.string}")
    return found


def _largest_function(paths: list[Path]) -> tuple[int, str]:
    best = (0, "")
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                best = max(best, (n, f"{path.relative_to(REPO)}:{node.lineno} {node.name}"))
    return best


def main() -> None:
    from roboicl_core import contracts, hookspecs, plugins
    from roboicl_core.config_nodes import GIVEN
    from roboicl_core.options import accepted
    from tests.test_architecture import PACKAGES, _cycles

    hooks = [n for n in dir(hookspecs) if n.startswith("roboicl_")]
    deprecated = [n for n in hooks if n.startswith("roboicl_register_")]
    anys = 0
    for fn in [getattr(hookspecs, n) for n in hooks] + [getattr(contracts.Registrar, n) for n in dir(contracts.Registrar)
                                                       if not n.startswith("_")]:
        anys += sum("Any" in str(a) for a in inspect.get_annotations(fn).values())
    core = sorted((REPO / "src" / "roboicl_core").rglob("*.py"))
    mentions = [m for p in core for m in _code_mentions(p)]
    conf = REPO / "src" / "roboicl_conf"
    registry = plugins.registry()
    groups = {plugins.group_of(k): k for k in GIVEN}
    plugin_configs = [str(p.relative_to(conf)) for p in conf.rglob("*.yaml")
                      if p.parent.name in groups and p.stem in registry.names(groups[p.parent.name])]
    undeclared = [f"{k}={n}" for k in GIVEN for n in registry.names(k) if accepted(registry.entries[k][n].obj) is None]
    modules = sorted(((len(p.read_text().splitlines()), str(p.relative_to(REPO))) for p in (REPO / "src").rglob("*.py")),
                     reverse=True)
    cycles = sum(len(_cycles(REPO / p)) for p in PACKAGES)
    print(f"hookspecs: {len(hooks)}, deprecated registration hooks: {len(deprecated)}")
    print(f"Any in the Registrar's methods and the hook signatures: {anys}")
    print(f"built-in plugin names in the core's code (not docstrings or comments): {len(mentions)}")
    for m in mentions:
        print(f"  {m}")
    print(f"plugin option YAMLs in the core's config: {len(plugin_configs)} {plugin_configs}")
    print(f"task YAMLs: {len(list((conf / 'task').glob('*.yaml'))) if (conf / 'task').exists() else 0}")
    print(f"registered factories that declare no options (**kwargs, unchecked): {len(undeclared)} {undeclared}")
    print(f"largest module: {modules[0][1]} ({modules[0][0]} lines)")
    n, where = _largest_function(sorted((REPO / "src").rglob("*.py")))
    print(f"largest function: {where} ({n} lines)")
    print(f"import circles within a package: {cycles}")
    for example in sorted((REPO / "examples").glob("roboicl-*-plugin")):
        files = sorted((example / "src").rglob("*.py"))
        total = sum(len(p.read_text().splitlines()) for p in files)
        print(f"{example.name}: {total} lines of Python in {len(files)} files "
              + ", ".join(f"{p.name} {len(p.read_text().splitlines())}" for p in files))


if __name__ == "__main__":
    main()
