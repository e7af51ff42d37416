"""Hydra config group options made from the registered factories' signatures: the one declaration.

``embodiment=franka``, ``model=scripted``, ``memory=anchored``, ``gate=jev`` or ``demos=lerobot`` select
a node of Hydra's ConfigStore that this module makes from the factory a plugin registered: its
keyword parameters with their defaults (a parameter without one is ``???``, which Hydra asks for),
plus ``name``, the plugin. No plugin writes a YAML file repeating its options, so the signature
(names, annotations, defaults) is the only schema: ``options.conform`` checks every value against
it, and ``COMMAND --help`` shows each option with the line its factory documents it with (an
``Options:`` section in the class or function docstring, ``name: what it does``).

Where the factory takes ``name`` itself (``model=litellm``: ``model.name`` is the model string it
serves), the node names the plugin as ``backend`` instead. Parameters whose default is not a config
value (a callable a test injects) are left out, and so are those the core passes itself (a
demonstration source's ``spec``, ``task``, ``embodiment`` and ``count``).

Making a node imports nothing heavy: a lazy factory's parameters are read from its module's source
(``ast``; a default may be a literal or a module-level constant), so composing a config imports no
simulator or provider SDK; only a factory whose source says more than that is imported to read its
signature.

A plugin may still ship a YAML file for a group option (through ``roboicl_config_searchpath``); it
is found before these nodes. Presets that are not one factory's options (``budget/litellm.yaml``,
``context/``, ``experiment/``) stay YAML files.
"""

from __future__ import annotations

import ast
import importlib.util
import inspect
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .options import _target, accepted, lazy
from .plugins import Registry, group_of

#: The parameters of a demonstration source that the core passes itself (not options).
DEMO_SOURCE_GIVEN = ("spec", "task", "embodiment", "count")

#: Plugin kinds with a config group, and the parameters the core passes each itself.
GIVEN: dict[str, tuple[str, ...]] = {"embodiment": (), "model": (), "memory": (), "gate": (),
                                     "demo_source": DEMO_SOURCE_GIVEN}

_PROVIDER = "roboicl"
_NOT_CONFIG = object()


def _config_value(value: Any) -> Any:
    """``value`` as a config holds it (a tuple becomes a list), or ``_NOT_CONFIG`` when it cannot be one."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)):
        items = [_config_value(v) for v in value]
        return _NOT_CONFIG if any(i is _NOT_CONFIG for i in items) else items
    if isinstance(value, Mapping):
        pairs = {str(k): _config_value(v) for k, v in value.items()}
        return _NOT_CONFIG if any(v is _NOT_CONFIG for v in pairs.values()) else pairs
    return _NOT_CONFIG


_REQUIRED = object()
"""A parameter without a default."""


class _Unknown(Exception):
    """The source does not tell a default (the module must be imported to read the signature)."""


def parameters(factory: Callable[..., Any]) -> dict[str, Any] | None:
    """``factory``'s keyword options and their defaults (``_REQUIRED`` for none), ``None`` if it takes any.

    A lazy factory not yet imported is read from its module's source when the source tells every
    default (``static_parameters``); anything else through ``inspect.signature``.
    """
    if isinstance(factory, lazy) and factory._resolved is None:
        try:
            return static_parameters(factory.target)
        except _Unknown:
            pass
    params = accepted(factory)
    if params is None:
        return None
    return {k: _REQUIRED if p.default is inspect.Parameter.empty else p.default for k, p in params.items()}


def static_parameters(target: str) -> dict[str, Any] | None:
    """The parameters of ``"package.module:Name"`` (a class's ``__init__`` or a function), from its source.

    Imports only the parent packages (to find the module's file). Raises ``_Unknown`` when a default
    is neither a literal nor a module-level constant (or one imported from a sibling module), when
    the class has no ``__init__`` of its own, or when the source cannot be found.
    """
    module, _, attr = target.partition(":")
    tree, path = _module_tree(module)
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == attr:
            init = next((n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"), None)
            if init is None:
                raise _Unknown(target)
            return _arguments(init.args, skip_first=True, constants=lambda n: _constant(tree, path, n))
        if isinstance(node, ast.FunctionDef) and node.name == attr:
            return _arguments(node.args, skip_first=False, constants=lambda n: _constant(tree, path, n))
    raise _Unknown(target)


def _module_tree(module: str) -> tuple[ast.Module, Path]:
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError) as exc:
        raise _Unknown(module) from exc
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        raise _Unknown(module)
    path = Path(spec.origin)
    return ast.parse(path.read_text()), path


def _arguments(args: ast.arguments, skip_first: bool, constants: Callable[[str], Any]) -> dict[str, Any] | None:
    if args.kwarg is not None:
        return None  # takes anything: declares nothing
    positional = [*args.posonlyargs, *args.args]
    defaults: list[ast.expr | None] = [None] * (len(positional) - len(args.defaults)) + list(args.defaults)
    pairs = list(zip(positional, defaults, strict=True))[1 if skip_first else 0:]
    pairs += list(zip(args.kwonlyargs, args.kw_defaults, strict=True))
    out: dict[str, Any] = {}
    for arg, default in pairs:
        if arg.arg.startswith("_") or arg in args.posonlyargs:
            continue
        out[arg.arg] = _REQUIRED if default is None else _default(default, constants)
    return out


def _default(node: ast.expr, constants: Callable[[str], Any]) -> Any:
    try:
        return ast.literal_eval(node)
    except ValueError:
        pass
    if isinstance(node, ast.Name):
        return constants(node.id)
    if isinstance(node, ast.Attribute):
        return _NOT_CONFIG  # e.g. time.sleep: an injected callable, not an option
    raise _Unknown(ast.dump(node))


def _constant(tree: ast.Module, path: Path, name: str, depth: int = 0) -> Any:
    """A module-level ``NAME = <literal>`` of ``tree`` (or of the sibling module it imports ``NAME`` from)."""
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        value = getattr(node, "value", None)
        if value is not None and any(isinstance(t, ast.Name) and t.id == name for t in targets):
            try:
                return ast.literal_eval(value)
            except ValueError as exc:
                raise _Unknown(name) from exc
        if (isinstance(node, ast.ImportFrom) and node.level == 1 and node.module and depth == 0
                and any((a.asname or a.name) == name for a in node.names)):
            sibling = path.with_name(node.module.replace(".", "/") + ".py")
            if sibling.is_file():
                original = next(a.name for a in node.names if (a.asname or a.name) == name)
                return _constant(ast.parse(sibling.read_text()), sibling, original, depth + 1)
    raise _Unknown(name)


def node_for(kind: str, name: str, factory: Callable[..., Any]) -> dict[str, Any] | None:
    """The group option ``kind=name`` as a plain dict (``None`` for a factory that declares nothing)."""
    params = parameters(factory)
    if params is None:
        return None
    takes_name = "name" in params
    node: dict[str, Any] = {"backend": name} if takes_name else {"name": name}
    for key, default in params.items():
        if key in GIVEN.get(kind, ()) or key == "backend":
            continue
        if default is _REQUIRED:
            node[key] = "???"
            continue
        value = _config_value(default)
        if value is not _NOT_CONFIG:
            node[key] = value
    return node


def store_nodes(registry: Registry) -> None:
    """Put every registered embodiment, model, memory, gate and demonstration source into ConfigStore."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for kind in GIVEN:
        group = group_of(kind)
        for name in registry.names(kind):
            node = node_for(kind, name, registry.entries[kind][name].obj)
            if node is not None:
                store.store(group=group, name=name, node=node, provider=_PROVIDER)


_SECTION = re.compile(r"^\s*(Options|Parameters|Args):\s*$")
_ENTRY = re.compile(r"^(\s*)`{0,2}(\w+)`{0,2}(?:\s*\([^)]*\))?:\s*(.*)$")


def parameter_docs(factory: Callable[..., Any]) -> dict[str, str]:
    """``option -> its line`` from the ``Options:`` section of the factory's docstring (class or function).

    The section lists ``name: what it does`` one per line, continuation lines indented further;
    a class is read from its own docstring, then its ``__init__``'s.
    """
    target = _target(factory)
    sources: Sequence[Any] = (target, target.__init__) if inspect.isclass(target) else (target,)
    docs: dict[str, str] = {}
    for source in sources:
        text = inspect.getdoc(source) or ""
        docs.update(_section_entries(text.splitlines()))
    return docs


def _section_entries(lines: Sequence[str]) -> dict[str, str]:
    found: dict[str, str] = {}
    inside, indent, last = False, 0, ""
    for line in lines:
        if _SECTION.match(line):
            inside, indent, last = True, -1, ""
            continue
        if not inside:
            continue
        if not line.strip():
            last = ""
            continue
        entry = _ENTRY.match(line)
        depth = len(line) - len(line.lstrip())
        if entry and (indent < 0 or depth == indent):
            indent, last = depth, entry.group(2)
            found[last] = entry.group(3).strip()
        elif last and depth > indent:
            found[last] = f"{found[last]} {line.strip()}".strip()
        else:
            inside = False
    return found


__all__ = ["DEMO_SOURCE_GIVEN", "GIVEN", "node_for", "parameter_docs", "parameters", "static_parameters", "store_nodes"]
