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
from typing import Any

import pluggy

from . import hookspecs
from .types import TaskSpec

ENTRY_POINT_GROUP = "roboicl"
DISABLE_AUTOLOAD_ENV = "ROBOICL_DISABLE_PLUGIN_AUTOLOAD"
DISTRIBUTION = "roboicl"

KINDS = ("embodiment", "task", "model", "memory", "gate", "demo_source")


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
        return table[name].obj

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


class Registrar:
    """What ``roboicl_register(registrar)`` receives: one method per kind a plugin can contribute.

    ``registrar.memory("gripper_events", GripperEventMemory)`` or, when the object carries its name,
    ``registrar.memory(GripperEventMemory)``; tasks are ``TaskSpec`` records and carry theirs
    (``registrar.task(spec)``, keyed by ``embodiment/name``).
    """

    def __init__(self, registry: Registry, plugin: str) -> None:
        self._registry, self._plugin = registry, plugin

    def _add(self, kind: str, args: tuple[Any, ...]) -> None:
        if len(args) == 1:
            (obj,) = args
            name = getattr(obj, "name", None)
            if not isinstance(name, str) or not name:
                raise TypeError(f"registrar.{kind}({obj!r}): the object has no .name; give it one, or "
                                f"register it as registrar.{kind}('<name>', obj)")
        elif len(args) == 2:
            name, obj = args
        else:
            raise TypeError(f"registrar.{kind} takes (obj) or (name, obj), got {len(args)} arguments")
        self._registry.add(kind, str(name), obj, self._plugin)

    def embodiment(self, *args: Any) -> None:
        """An embodiment factory: ``factory(**embodiment options) -> Embodiment``."""
        self._add("embodiment", args)

    def task(self, spec: TaskSpec) -> None:
        """A task: a ``roboicl_core.types.TaskSpec`` naming its embodiment."""
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"registrar.task expects a TaskSpec, got {type(spec).__name__}")
        self._registry.add("task", f"{spec.embodiment}/{spec.name}", spec, self._plugin)

    def model(self, *args: Any) -> None:
        """A model backend factory: ``factory(**model options) -> ModelBackend``."""
        self._add("model", args)

    def memory(self, *args: Any) -> None:
        """A memory selector factory: ``factory(**memory options) -> MemorySelector``."""
        self._add("memory", args)

    def gate(self, *args: Any) -> None:
        """An action-reuse gate factory: ``factory(**gate options) -> Gate``."""
        self._add("gate", args)

    def demo_source(self, *args: Any) -> None:
        """A demonstration source factory: ``factory(spec=, task=, embodiment=, count=, **options)``."""
        self._add("demo_source", args)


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


#: Hooks of the earlier API, one per kind, and the registrar method each now calls.
LEGACY_HOOKS = {
    "roboicl_register_embodiments": "embodiment",
    "roboicl_register_tasks": "task",
    "roboicl_register_models": "model",
    "roboicl_register_memory_selectors": "memory",
    "roboicl_register_gates": "gate",
    "roboicl_register_demo_sources": "demo_source",
}


def fill_registry(pm: pluggy.PluginManager, registry: Registry) -> None:
    """Call every registration hook of ``pm``'s plugins into ``registry``.

    ``roboicl_register(registrar)`` first, then the per-kind hooks of the earlier API, each given the
    matching ``Registrar`` method as its ``register`` (pluggy warned when such a plugin was registered).
    """
    for impl in pm.hook.roboicl_register.get_hookimpls():
        impl.function(registrar=Registrar(registry, pm.get_name(impl.plugin) or "?"))
    for hook_name, method in LEGACY_HOOKS.items():
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            impl.function(register=getattr(Registrar(registry, pm.get_name(impl.plugin) or "?"), method))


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
