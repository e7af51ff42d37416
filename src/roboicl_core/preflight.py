"""Command-line checks made before Hydra runs, so its multi-line errors become one line with the fix.

Hydra reports an unknown config option (``model=nope``), a key that does not exist
(``model.model=...``) or an argument that is not an override (``... record``) in several lines and
exits with status 1; a run directory that is a file ends in a traceback. ``preflight`` composes the
same overrides with Hydra's compose API first and turns such a failure into one
``roboicl: error: ...`` line (exit status 2). Command lines with flags (``-m``, ``--cfg``,
``--help``) are left to Hydra, which reports those itself.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .options import closest, did_you_mean

#: Flags that hand the command line to Hydra unchecked (multiruns, config printing, help).
HYDRA_FLAGS = ("-",)


def compose(overrides: list[str]) -> Any:
    """The config these overrides compose (Hydra's compose API; no job, no run directory)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            return hydra_compose("config", overrides=overrides)
    finally:
        GlobalHydra.instance().clear()


def group_options(group: str) -> list[str]:
    """The options of a config group (``model`` -> ``litellm, replay, scripted``)."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            return sorted(GlobalHydra.instance().config_loader().get_group_options(group))
    finally:
        GlobalHydra.instance().clear()


def _composed_without(overrides: list[str], key: str) -> Any:
    """The config of the other overrides (those not setting ``key``), or ``None`` if they fail too."""
    try:
        return compose([o for o in overrides if o.lstrip("+~").partition("=")[0] != key])
    except Exception:  # the other overrides are wrong as well: no suggestion
        return None


def _value_of(overrides: list[str], key: str) -> str | None:
    for o in reversed(overrides):
        k, eq, v = o.lstrip("+~").partition("=")
        if eq and k == key:
            return v
    return None


def _options_holding(group: str, knob: str, current: str | None, need: str | None = None) -> list[str]:
    """The other options of ``group`` whose config has ``knob`` (and ``need``, when given)."""
    found = []
    for option in group_options(group):
        if option == current:
            continue
        try:
            node = compose([f"{group}={option}"]).get(group)
        except Exception:  # an option that does not compose alone: not a suggestion
            continue
        if node is not None and knob in node and (need is None or need in node):
            found.append(option)
    return found


def _other_option_hint(key: str, cfg: Any) -> str:
    """`` model.api_base is an option of model=litellm; add model=litellm.`` when another option has it."""
    group, _, knob = key.partition(".")
    if not knob or "." in knob or group not in _groups():
        return ""
    current = cfg.get(group, {}).get("name") if cfg is not None and cfg.get(group) is not None else None
    holders = _options_holding(group, knob, current)
    if not holders:
        return ""
    return (f" {key} is an option of {' and '.join(f'{group}={h}' for h in holders)}"
            f"{f', not of {group}={current}' if current else ''}; add {group}={holders[0]}.")


def _groups() -> list[str]:
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.object_type import ObjectType

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            loader = GlobalHydra.instance().config_loader()
            return [g for g in loader.get_group_options("", results_filter=ObjectType.GROUP) if g != "hydra"]
    finally:
        GlobalHydra.instance().clear()


def _close_key(key: str, cfg: Any, overrides: list[str]) -> str:
    """`` did you mean shots=3?`` for a misspelt key, from the keys beside it in the composed config."""
    from omegaconf import OmegaConf

    parent, _, last = key.rpartition(".")
    if cfg is None:
        return ""
    node = OmegaConf.select(cfg, parent) if parent else cfg
    if not OmegaConf.is_dict(node):
        return ""
    known = [str(k) for k in node] + ([] if parent else _groups())
    close = closest(last, known)
    if close is None:
        return ""
    value = _value_of(overrides, key)
    fixed = f"{parent + '.' if parent else ''}{close}"
    # A top-level knob is shown with its value (shots=3); a nested one may be a key: its name only.
    return f" Did you mean {fixed}={value}?" if value is not None and not parent else f" Did you mean {fixed}?"


def _declared_by(key: str, cfg: Any) -> str:
    """`` (embodiment=franka's options are the parameters of FrankaEmbodiment in ...)`` for a plugin group's key."""
    from . import plugins
    from .options import declared_in

    group = key.partition(".")[0]
    kind = plugins.kind_of(group)
    node = cfg.get(group) if cfg is not None else None
    name = (node.get("backend") or node.get("name")) if node is not None and hasattr(node, "get") else None
    table = plugins.registry().entries.get(kind, {})
    if not name or name not in table:
        return ""
    return f" ({group}={name}'s options are the parameters of {declared_in(table[name].obj)})"


def _task_options(overrides: list[str], listed: list[str]) -> list[str]:
    """The tasks of the command line's embodiment (Hydra lists every embodiment's task files)."""
    from . import plugins

    emb = _value_of(overrides, "embodiment")
    if emb is None:
        cfg = _composed_without(overrides, "task")
        emb = str(cfg.embodiment.name) if cfg is not None else None
    names = sorted(t.name for t in plugins.registry().tasks_for(str(emb))) if emb else []
    return [n for n in listed if n in names] or names or listed


def _one_line(exc: Exception, overrides: Sequence[str] = ()) -> str:
    text = str(exc).strip()
    overrides = list(overrides)
    missing = re.search(r"Could not find '([^'/]+)/([^']+)'", text)
    if missing:
        group, choice = missing.groups()
        options = re.findall(r"^\t(\S+)$", text, flags=re.M)
        if group == "task":
            options = _task_options(overrides, options)
        listed = f"; use one of: {', '.join(options)}" if options else ""
        return f"{group}={choice} is not a known {group} option{did_you_mean(choice, options, f'{group}=')}{listed}."
    override = re.search(r"Could not override '([^']+)'", text)
    if override:
        key = override.group(1)
        cfg = _composed_without(overrides, key)
        hint = (_other_option_hint(key, cfg) or _close_key(key, cfg, overrides)) + _declared_by(key, cfg)
        return (f"{key} is not a setting of this config, so it cannot be overridden.{hint} Check the spelling "
                f"(`python -m roboicl_core --cfg job` prints every setting) or add a new key with +{key}=...")
    parse = re.search(r"Error parsing override '([^']*)'", text)
    if parse:
        bad = parse.group(1)
        return (f"'{bad}' is not a key=value override; a command goes first "
                f"(`python -m roboicl_core record key=value ...`), then overrides like shots=3.")
    return text.splitlines()[0] if text else type(exc).__name__


def _plugin_named_by_a_model_string(cfg: Any, overrides: list[str]) -> str | None:
    """``model.name=gpt-4o`` under a model whose ``name`` is the plugin (model=scripted): which model takes it."""
    from . import plugins

    value = _value_of(overrides, "model.name")
    node = cfg.get("model")
    if value is None or node is None or "backend" in node:
        return None
    try:
        plugins.registry().get("model", str(node.get("name")))
        return None
    except LookupError:
        pass
    before = _composed_without(overrides, "model.name")
    current = str(before.model.name) if before is not None else "?"
    holders = _options_holding("model", "name", None, need="backend")
    if not holders:
        return None
    return (f"model.name={value} names no model plugin (under model={current}, model.name is the plugin's name); "
            f"model.name is an option of model={holders[0]}, the model string it serves; add model={holders[0]}: "
            f"python -m roboicl_core model={holders[0]} model.name={value}")


def preflight(command: str, args: list[str]) -> str | None:
    """The one-line problem with this command line, or ``None`` when Hydra may run it."""
    if any(a.startswith(HYDRA_FLAGS) for a in args):
        return None
    hydra_overrides = [a for a in args if a.lstrip("+~").startswith("hydra.")]
    for a in hydra_overrides:
        key, _, value = a.lstrip("+~").partition("=")
        if key in ("hydra.run.dir", "hydra.sweep.dir") and value and Path(value).exists() and not Path(value).is_dir():
            return f"{key}={value} is a file, not a directory; give the run a directory ({key}=runs/NAME)."
    overrides = [a for a in args if a not in hydra_overrides]
    if command != "run":
        overrides.append(f"command={command}")
    try:
        cfg = compose(overrides)
    except Exception as exc:  # Hydra's and OmegaConf's errors share no base class worth naming
        return _one_line(exc, overrides)
    return _plugin_named_by_a_model_string(cfg, overrides)


def _quoted(value: str) -> str:
    """``value`` as a Hydra override value (quoted when it holds more than path characters)."""
    if re.fullmatch(r"[\w./~+-]+", value):
        return value
    return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"


def pin_for_workers(args: list[str], cwd: Path | None = None, environ: dict[str, str] | None = None) -> list[str]:
    """A multirun's command line with what a remote launcher's workers would resolve differently.

    Hydra's Ray launcher runs each job in a cluster worker: a relative ``hydra.sweep.dir`` would be
    taken from the worker's directory (where ``ray start`` ran) and ``${oc.env:ROBOICL_DEMO_STORE}``
    from the worker's environment. A relative sweep directory given here is made absolute and a
    store chosen by ``ROBOICL_DEMO_STORE`` is passed as ``demo_store=...`` (the default sweep
    directory is under ``ROBOICL_LAUNCH_DIR``, see ``roboicl_conf/config.yaml``). Other command lines are returned as is.
    """
    if not any(a in ("-m", "--multirun") for a in args):
        return list(args)
    cwd = Path.cwd() if cwd is None else cwd
    environ = dict(os.environ) if environ is None else environ
    out = []
    for a in args:
        key, eq, value = a.partition("=")
        if key.lstrip("+") == "hydra.sweep.dir" and eq and value and not value.startswith(("/", "$")):
            a = f"{key}={_quoted(str(cwd / value))}"
        out.append(a)
    store = environ.get("ROBOICL_DEMO_STORE")
    if store and not any(a.lstrip("+").startswith("demo_store=") for a in args):
        out.append(f"demo_store={_quoted(str(Path(store).expanduser().absolute()))}")
    return out


__all__ = ["compose", "group_options", "pin_for_workers", "preflight"]
