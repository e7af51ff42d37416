"""One pluggy manager, the entry-point group ``roboicl``, and the registry it fills.

Built-in plugins are listed in ``pyproject.toml`` under the same entry-point group third parties
use, so they are loaded through the same door. ``ROBOICL_DISABLE_PLUGIN_AUTOLOAD=1`` loads only the
built-ins (tests use it); a third-party plugin that fails to import turns into a warning.
"""

from __future__ import annotations

import importlib.metadata as importlib_metadata
import os
import warnings
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import pluggy

from . import hookspecs
from .contracts import Registrar
from .options import Checked
from .types import TaskSpec

ENTRY_POINT_GROUP = "roboicl"
DISABLE_AUTOLOAD_ENV = "ROBOICL_DISABLE_PLUGIN_AUTOLOAD"
DISTRIBUTION = "roboicl"

KINDS = ("embodiment", "task", "model", "memory", "gate", "demo_source")

#: The config group a kind's options are set under, where it is not the kind's name (``demos.path=...``).
CONFIG_GROUPS = {"demo_source": "demos"}


def group_of(kind: str) -> str:
    """The config group ``kind``'s options are set under (``demo_source`` -> ``demos``)."""
    return CONFIG_GROUPS.get(kind, kind)


def kind_of(group: str) -> str:
    """The plugin kind a config group selects (``demos`` -> ``demo_source``)."""
    return next((k for k, g in CONFIG_GROUPS.items() if g == group), group)


class UnknownPluginError(LookupError):
    """A name that no registered plugin provides; the message lists the known names."""


class PluginWarning(UserWarning):
    """A third-party plugin could not be loaded; discovery goes on without it."""


@dataclass
class Registered:
    name: str
    obj: Any
    plugin: str


@dataclass
class Registry:
    """What the loaded plugins registered, by kind."""

    entries: dict[str, dict[str, Registered]] = field(
        default_factory=lambda: {k: {} for k in KINDS}
    )

    def add(self, kind: str, name: str, obj: Any, plugin: str) -> None:
        table = self.entries[kind]
        if name in table and table[name].plugin != plugin:
            warnings.warn(
                f"{kind} {name!r} from plugin {plugin!r} replaces the one from {table[name].plugin!r}",
                PluginWarning,
                stacklevel=3,
            )
        table[name] = Registered(name, obj, plugin)

    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def get(self, kind: str, name: str) -> Any:
        table = self.entries[kind]
        if name not in table:
            known = ", ".join(sorted(table)) or "(none)"
            raise UnknownPluginError(
                f"unknown {kind} {name!r}; known {kind}s: {known}. "
                f"Pick one of those, or install the plugin that provides {name!r} "
                f"(`python -m roboicl_core plugins` lists what is loaded)."
            )
        obj = table[name].obj
        # Every factory is handed out checked: its signature is the one declaration of its options.
        return obj if kind == "task" else Checked(group_of(kind), name, obj)

    def tasks_for(self, embodiment: str) -> list[TaskSpec]:
        return [
            r.obj for r in self.entries["task"].values() if r.obj.embodiment == embodiment
        ]

    def task(self, embodiment: str, name: str) -> TaskSpec:
        tasks = {t.name: t for t in self.tasks_for(embodiment)}
        if name not in tasks:
            known = ", ".join(sorted(tasks)) or "(none)"
            raise UnknownPluginError(
                f"unknown task {name!r} for embodiment {embodiment!r}; known tasks: {known}. "
                f"Set task=<one of those>."
            )
        return tasks[name]


@dataclass
class PluginInfo:
    name: str
    version: str
    distribution: str
    hooks: list[str]
    registers: dict[str, list[str]]
    builtin: bool


class _Manager:
    def __init__(self) -> None:
        self.pm = pluggy.PluginManager("roboicl")
        self.pm.add_hookspecs(hookspecs)
        self.registry = Registry()
        self.dists: dict[str, tuple[str, str, bool]] = {}  # plugin name -> (dist, version, builtin)
        self._load()
        self._fill_registry()

    def _load(self) -> None:
        autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip().lower() not in {"1", "true", "yes"}
        for ep in sorted(
            importlib_metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name
        ):
            dist = ep.dist.name if ep.dist is not None else "?"
            builtin = _normalise(dist) == DISTRIBUTION
            if not builtin and not autoload:
                continue
            if self.pm.has_plugin(ep.name):
                continue
            try:
                plugin = ep.load()
                unknown = _misspelled_hooks(plugin)
                if unknown:
                    raise pluggy.PluginValidationError(
                        plugin,
                        f"plugin {ep.name!r} implements unknown hooks {', '.join(unknown)}; "
                        f"the hooks are listed in roboicl_core/hookspecs.py",
                    )
                self.pm.register(plugin, name=ep.name)
            except Exception as exc:  # a broken third-party plugin must not break discovery
                if builtin:
                    raise
                warnings.warn(
                    f"plugin {ep.name!r} from {dist} failed to load and is skipped: "
                    f"{type(exc).__name__}: {exc}",
                    PluginWarning,
                    stacklevel=2,
                )
                continue
            version = ep.dist.version if ep.dist is not None else "?"
            self.dists[ep.name] = (dist, version, builtin)

    def _fill_registry(self) -> None:
        fill_registry(self.pm, self.registry)

    def info(self) -> list[PluginInfo]:
        out = []
        for name, plugin in self.pm.list_name_plugin():
            hooks = sorted(h.name for h in self.pm.get_hookcallers(plugin) or [])
            registers: dict[str, list[str]] = {}
            for kind, table in self.registry.entries.items():
                mine = sorted(r.name for r in table.values() if r.plugin == name)
                if mine:
                    registers[kind] = mine
            dist, version, builtin = self.dists.get(name, ("?", "?", False))
            out.append(PluginInfo(name, version, dist, hooks, registers, builtin))
        return sorted(out, key=lambda p: (not p.builtin, p.name))


def fill_registry(pm: pluggy.PluginManager, registry: Registry) -> None:
    """Call ``roboicl_register(registrar)`` of ``pm``'s plugins into ``registry``, in hook order.

    One plugin at a time, through pluggy's own hook caller (``subset_hook_caller`` leaves out the
    others), so each gets a ``Registrar`` that records its entries as that plugin's.
    """
    hook = pm.hook.roboicl_register
    plugins = [impl.plugin for impl in hook.get_hookimpls()]
    for plugin in plugins:
        name = pm.get_name(plugin) or "?"
        caller = pm.subset_hook_caller(hook.name, remove_plugins=[p for p in plugins if p is not plugin])
        caller(registrar=Registrar(partial(registry.add, plugin=name)))


def _misspelled_hooks(plugin: Any) -> list[str]:
    """Names that look like RoboICL hooks (``roboicl_*``) but are not in the hookspecs."""
    known = {n for n in dir(hookspecs) if n.startswith("roboicl_")}
    return sorted(
        n for n in dir(plugin)
        if n.startswith("roboicl_") and callable(getattr(plugin, n, None)) and n not in known
    )


def _normalise(name: str) -> str:
    return name.lower().replace("_", "-")


_MANAGER: _Manager | None = None


def manager() -> _Manager:
    """The process-wide plugin manager, loaded on first use."""
    global _MANAGER
    if _MANAGER is None:
        _MANAGER = _Manager()
    return _MANAGER


def reload() -> _Manager:
    """Forget the loaded plugins and load them again (tests that change the environment use it)."""
    global _MANAGER
    _MANAGER = None
    return manager()


def registry() -> Registry:
    return manager().registry


def hook() -> Any:
    """The pluggy hook relay (``hook().roboicl_before_act(chunk=..., context=...)``)."""
    return manager().pm.hook


def config_searchpaths() -> list[str]:
    """Every Hydra search path contributed by a plugin, in load order, without duplicates."""
    paths: list[str] = []
    for result in manager().pm.hook.roboicl_config_searchpath():
        for p in [result] if isinstance(result, str) else list(result or []):
            if p not in paths:
                paths.append(p)
    return paths
