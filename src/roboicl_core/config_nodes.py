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

A plugin may still ship a YAML file for a group option (through ``roboicl_config_searchpath``); it
is found before these nodes. Presets that are not one factory's options (``budget/litellm.yaml``,
``context/``, ``experiment/``) stay YAML files.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from .options import _target, accepted
from .plugins import CONFIG_GROUPS, Registry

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


def node_for(kind: str, name: str, factory: Callable[..., Any]) -> dict[str, Any] | None:
    """The group option ``kind=name`` as a plain dict (``None`` for a factory that declares nothing)."""
    params = accepted(factory)
    if params is None:
        return None
    takes_name = "name" in params
    node: dict[str, Any] = {"backend": name} if takes_name else {"name": name}
    for key, param in params.items():
        if key in GIVEN.get(kind, ()) or key == "backend":
            continue
        if param.default is inspect.Parameter.empty:
            node[key] = "???"
            continue
        value = _config_value(param.default)
        if value is not _NOT_CONFIG:
            node[key] = value
    return node


def store_nodes(registry: Registry) -> None:
    """Put every registered embodiment, model, memory, gate and demonstration source into ConfigStore."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for kind in GIVEN:
        group = CONFIG_GROUPS.get(kind, kind)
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


__all__ = ["DEMO_SOURCE_GIVEN", "GIVEN", "node_for", "parameter_docs", "store_nodes"]
