"""Resolve a composed Hydra config into checked run settings, before any simulator or model starts.

Every user mistake that can be seen from the config alone (unknown plugin names, an impossible
image budget, a horizon the tool schema cannot hold, a nonsensical knob) fails here with one message
that names the fix.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, cast

from .budget import KNOBS as BUDGET_KNOBS
from .budget import Budget
from .config_nodes import DEMO_SOURCE_GIVEN
from .episode import EpisodeSettings
from .options import OptionError, conform, task_named
from .plugins import Registry
from .types import WINDOW_METHODS, TaskSpec

MAX_HORIZON = 50
"""Largest H the act tool schema accepts (rows per call)."""


class ConfigError(ValueError):
    """A configuration that cannot run; the message says which knob to change."""


@dataclass(frozen=True)
class RunSettings:
    command: str
    embodiment: str
    embodiment_options: dict[str, Any]
    tasks: tuple[TaskSpec, ...]
    model: str
    model_options: dict[str, Any]
    memory: str
    memory_options: dict[str, Any]
    gate: str
    gate_options: dict[str, Any]
    shots: int
    blocks_per_demo: int
    episode: EpisodeSettings
    """What each episode runs with (H, B, the image cap, step limit, corrections, plan rows, budget),
    handed to the episode loop as it is."""
    layouts: tuple[int, ...]
    seed: int
    episodes: int
    demo_store: str
    run_dir: str
    video: bool
    window_method: str = "uniform"
    """How TRAIN windows are chosen: ``uniform`` (the paper's rule), ``terminal_fallback`` (the last window ends at
    the latest valid start, the terminal observation behind a gap; a task's ``terminal_fallback`` flag forces it)
    or ``gripper_events`` (the shot-scaling heuristic)."""
    append: bool = False
    """``record +append=true``: record ``episodes`` more demonstrations than those stored."""
    repair: bool = False
    """``record +repair=true``: first keep a damaged store's good demonstrations (``DemoStore.repair``)."""
    blocks_auto: bool = False
    """``blocks_per_demo=auto``: J may be lowered to what a short demonstration holds."""
    slots_auto: bool = False
    """``memory_slots=auto``: B is the paper's setting for the shot count (``auto_slots``)."""
    concurrency: int = 1
    """Episodes in flight at once, each in its own worker process; not part of the fingerprint."""
    demos: str = "store"
    """Where TRAIN demonstrations come from: ``store`` (recorded here) or a ``demo_source`` plugin."""
    demos_options: dict[str, Any] = field(default_factory=dict)
    export: dict[str, Any] = field(default_factory=dict)
    rate_limits: dict[str, Any] = field(default_factory=dict)
    """``model.max_requests_per_minute`` / ``model.max_tokens_per_minute``, shared by all workers of the run."""
    tracking: dict[str, Any] = field(default_factory=dict)
    """``tracking.*`` (mlflow, uri, experiment): what the tracking plugin logs to."""
    executor: str = "local"
    """Where episodes run: ``local`` (this machine) or ``ray`` (a Ray cluster); not in the fingerprint."""
    executor_options: dict[str, Any] = field(default_factory=dict)
    """``executor.*`` of ``executor=ray``: address, num_cpus, env."""
    """``export.*`` (format, out, episodes, env_type, overwrite) for the ``export`` command."""

    def step_limit_for(self, task: TaskSpec) -> int:
        return self.episode.step_limit or task.step_limit

    def episode_for(self, task: TaskSpec) -> EpisodeSettings:
        """What ``task``'s episodes run with: ``episode`` with H resolved for the task (``horizon=auto``: from
        its step limit) and checked against ``plan_rows``, once per task; every runner reads H here."""
        resolved = self._task_episodes.get(task.name)
        return resolved if resolved is not None else self.episode.for_task(task)

    @cached_property
    def _task_episodes(self) -> dict[str, EpisodeSettings]:
        """``episode`` resolved for each selected task; ``resolve`` computes it (and so checks it) first."""
        try:
            return {task.name: self.episode.for_task(task) for task in self.tasks}
        except ValueError as exc:  # plan_rows below a task's H
            raise ConfigError(str(exc)) from None


def auto_blocks(shots: int) -> int:
    """J per demonstration: the paper's one-shot setting (12) or its shot-scaling setting (5)."""
    return 12 if shots <= 1 else 5


def auto_slots(shots: int) -> int:
    """B LIVE slots: zero-shot 25, one-shot 12, shot scaling 5 (paper §4)."""
    if shots == 0:
        return 25
    return 12 if shots == 1 else 5


def _options(node: Mapping[str, Any] | None) -> tuple[str, dict[str, Any]]:
    """(plugin name, factory options). ``backend`` names the plugin when ``name`` is an option of it
    (``model=litellm model.name=anthropic/...``); otherwise ``name`` is the plugin."""
    data = dict(node or {})
    backend = data.pop("backend", None)
    name = backend or data.pop("name", None)
    return name, data


def _int(cfg: Mapping[str, Any], key: str, minimum: int, default: int | None = None) -> int:
    value = cfg.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{key}={value!r} is not valid; set {key} to an integer >= {minimum}.")
    return value


def _budget(node: Any) -> Budget:
    """``budget.*``: counts are integers >= 1, dollars numbers > 0, ``null`` unlimited."""
    if node is None:
        return Budget()
    if not isinstance(node, Mapping):
        raise ConfigError(f"budget={node!r} is not valid; set budget.<knob>=... ({', '.join(BUDGET_KNOBS)}).")
    unknown = sorted(set(node) - set(BUDGET_KNOBS))
    if unknown:
        raise ConfigError(f"unknown budget knob(s) {', '.join(unknown)}; known: {', '.join(BUDGET_KNOBS)}.")
    values: dict[str, Any] = {}
    for key in BUDGET_KNOBS:
        value = node.get(key)
        if value is None:
            continue
        if key.endswith("_usd"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ConfigError(f"budget.{key}={value!r} is not valid; use null (unlimited) or dollars > 0.")
            value = float(value)
        elif isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"budget.{key}={value!r} is not valid; use null (unlimited) or an integer >= 1.")
        values[key] = value
    return Budget(**values)


KNOWN_KEYS = frozenset({
    "embodiment", "task", "tasks", "model", "memory", "gate", "command", "shots", "blocks_per_demo",
    "memory_slots", "horizon", "layouts", "seed", "image_cap", "max_corrections", "episodes",
    "step_limit", "demo_store", "run_dir", "video", "plan_rows",
    "max_reused_segments", "budget", "concurrency", "export", "demos", "tracking", "executor",
    "window_method", "append", "repair",
})
"""Every top-level setting: each is a field of ``RunSettings`` (or read into one)."""


def _tasks(cfg: Mapping[str, Any], registry: Registry, emb_name: str, default_task: str | None) -> tuple[TaskSpec, ...]:
    """``task`` (one, from its group) or ``tasks`` (``all`` or a list), checked against the embodiment."""
    task_node = cfg.get("task")
    tasks_knob = cfg.get("tasks")
    if tasks_knob is not None:
        # `tasks=all` or `tasks=[lift,stack]`: several tasks in one suite (the `task` group holds one).
        task_node = tasks_knob if isinstance(tasks_knob, str) else [str(t) for t in tasks_knob]
    task_names: list[str | None]
    if isinstance(task_node, Mapping):
        task_names = [task_node.get("name")]
        task_emb = task_node.get("embodiment")
        if task_emb and task_emb != emb_name:
            raise ConfigError(
                f"task {task_names[0]!r} belongs to embodiment {task_emb!r}, not {emb_name!r}; "
                f"pass embodiment={task_emb} or pick a task of {emb_name!r}."
            )
    elif isinstance(task_node, str):
        task_names = [t.strip() for t in task_node.split(",") if t.strip()]
    elif task_node is None:
        task_names = [default_task] if default_task else []
    else:
        task_names = list(task_node)
    if task_names == ["all"]:
        return tuple(sorted(registry.tasks_for(emb_name), key=lambda t: t.name))
    if not task_names or not all(task_names):
        raise ConfigError(f"no task selected for {emb_name!r}; pass task=<name>.")
    single = tasks_knob is None
    return tuple(task_named(registry, emb_name, cast(str, n), single) for n in task_names)  # all() rejected a missing name


def _checked(registry: Registry, kind: str, name: str, options: Mapping[str, Any], group: str | None = None,
             given: tuple[str, ...] = ()) -> dict[str, Any]:
    """The plugin exists and its factory takes these options, of its declared types (``given``: those the
    core passes itself); returns them as the factory takes them (``options.conform``)."""
    factory = registry.get(kind, name)
    try:
        values = conform(group or kind, name, factory, {**options, **dict.fromkeys(given)})
    except OptionError as exc:
        raise ConfigError(str(exc)) from None
    return {k: v for k, v in values.items() if k not in given}


def _plugin_choices(cfg: Mapping[str, Any], registry: Registry) -> dict[str, Any]:
    """The model, memory, gate and demonstration-source plugins and their options, each checked."""
    model_name, model_opts = _options(cfg.get("model"))
    # Provider limits are the run's (shared by its worker processes), not a backend option.
    rate_limits = {k: model_opts.pop(k) for k in RATE_KNOBS if k in model_opts}
    for key, value in rate_limits.items():
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ConfigError(f"model.{key}={value!r} is not valid; use null (no limit) or an integer >= 1.")
    model_opts = _checked(registry, "model", model_name or "?", model_opts)
    memory_name, memory_opts = _options(cfg.get("memory"))
    memory_opts = _checked(registry, "memory", memory_name or "?", memory_opts)
    gate_name, gate_opts = _options(cfg.get("gate"))
    gate_opts = _checked(registry, "gate", gate_name or "none", gate_opts)
    demos_name, demos_opts = _options(cfg.get("demos"))
    demos_name = demos_name or "store"
    if demos_name != "store":
        demos_opts = _checked(registry, "demo_source", demos_name, demos_opts, group="demos",
                              given=DEMO_SOURCE_GIVEN)
        if demos_opts.get("path") in (None, "", "???"):
            raise ConfigError(f"demos={demos_name} needs demos.path=<the dataset>; or use demos=store.")
    return {"model": model_name, "model_options": model_opts, "rate_limits": rate_limits, "memory": memory_name,
            "memory_options": memory_opts, "gate": gate_name or "none", "gate_options": gate_opts,
            "demos": demos_name, "demos_options": demos_opts}


def _rows_per_call(cfg: Mapping[str, Any]) -> tuple[int | str, int | None, int | None]:
    """``horizon`` (auto or 1..MAX_HORIZON), ``plan_rows`` and ``max_reused_segments`` (null or >= 1)."""
    horizon = cfg.get("horizon", "auto")
    if horizon not in ("auto", None):
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ConfigError(f"horizon={horizon!r} is not valid; use auto or an integer >= 1.")
        if horizon > MAX_HORIZON:
            raise ConfigError(
                f"horizon={horizon} is above the act tool's limit of {MAX_HORIZON} rows per call; "
                f"use horizon<={MAX_HORIZON} or horizon=auto."
            )
    plan_rows = cfg.get("plan_rows")
    if plan_rows is not None:
        if isinstance(plan_rows, bool) or not isinstance(plan_rows, int) or plan_rows < 1:
            raise ConfigError(f"plan_rows={plan_rows!r} is not valid; use null or an integer >= 1.")
        if plan_rows > MAX_HORIZON:
            raise ConfigError(
                f"plan_rows={plan_rows} is above the act tool's limit of {MAX_HORIZON} rows per call; "
                f"use plan_rows<={MAX_HORIZON}."
            )
    max_reused = cfg.get("max_reused_segments")
    if max_reused is not None and (isinstance(max_reused, bool) or not isinstance(max_reused, int)
                                   or max_reused < 1):
        raise ConfigError(
            f"max_reused_segments={max_reused!r} is not valid; use null or an integer >= 1."
        )
    return (horizon if horizon is not None else "auto"), plan_rows, max_reused


def _layouts(cfg: Mapping[str, Any]) -> tuple[int, ...]:
    layouts_cfg = cfg.get("layouts", 1)
    if isinstance(layouts_cfg, int) and not isinstance(layouts_cfg, bool):
        if layouts_cfg < 1:
            raise ConfigError(f"layouts={layouts_cfg} is not valid; use a count >= 1 or a list like [0,3].")
        return tuple(range(layouts_cfg))
    layouts = tuple(layouts_cfg)
    if not layouts or any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in layouts):
        raise ConfigError(f"layouts={list(layouts)} is not valid; list layout indices >= 0, like [0,3].")
    return layouts


def _run_knobs(cfg: Mapping[str, Any]) -> tuple[int, bool, int | None]:
    """``seed`` (>= 0), ``video`` (a boolean), ``window_method`` (a known rule) and ``step_limit``."""
    seed = cfg.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"seed={seed!r} is not valid; set seed to an integer >= 0.")
    video = cfg.get("video", True)
    if not isinstance(video, bool):
        raise ConfigError(f"video={video!r} is not valid; use video=true or video=false.")
    method = cfg.get("window_method")
    if method is not None and method not in WINDOW_METHODS:
        close = difflib.get_close_matches(str(method), WINDOW_METHODS, n=1)
        raise ConfigError(f"window_method={method!r} is not valid; use one of {', '.join(WINDOW_METHODS)}"
                          + (f" (did you mean window_method={close[0]}?)" if close else "") + ".")
    step_limit = cfg.get("step_limit")
    if step_limit is not None and (not isinstance(step_limit, int) or step_limit < 1):
        raise ConfigError(f"step_limit={step_limit!r} is not valid; use null or an integer >= 1.")
    return seed, video, step_limit


def _command(cfg: Mapping[str, Any]) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """The command, with the ``export.*`` and ``tracking.*`` knobs it reads."""
    command = cfg.get("command", "run")
    if command not in ("run", "record", "export"):
        raise ConfigError(f"command={command!r} is not valid; use run, record or export.")
    export = dict(cfg.get("export") or {})
    tracking = dict(cfg.get("tracking") or {})
    if tracking.get("mlflow"):
        _require("mlflow", "tracking.mlflow=true needs MLflow; install the extra: pip install 'roboicl[tracking]'.")
        if not (tracking.get("uri") or os.environ.get("MLFLOW_TRACKING_URI")):  # default: SQLite, not in mlflow-skinny
            _require("sqlalchemy", "tracking.mlflow=true stores runs in SQLite by default, which needs the full "
                     "mlflow package (mlflow-skinny has no database store); install the extra: "
                     "pip install 'roboicl[tracking]', or give tracking.uri=<server or directory>.")
    if tracking.get("wandb"):
        _require("wandb", "tracking.wandb=true needs W&B; install the extra: pip install 'roboicl[wandb]'.")
        if tracking.get("wandb_mode", "offline") not in ("offline", "online"):
            raise ConfigError(f"tracking.wandb_mode={tracking.get('wandb_mode')!r} is not valid; use offline or online.")
    if command == "export":
        from .export import FORMATS

        if export.get("format") not in FORMATS:
            raise ConfigError(f"export.format={export.get('format')!r} is not valid; use one of {', '.join(FORMATS)}.")
        count = export.get("episodes")
        if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count < 1):
            raise ConfigError(f"export.episodes={count!r} is not valid; use null (all) or an integer >= 1.")
    return command, export, tracking


def _require(module: str, problem: str) -> None:
    """``problem`` (which names the extra to install) when ``module`` is not importable."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise ConfigError(problem)


#: ``executor=<name>``: the options each executor takes.
EXECUTORS = {"local": frozenset(), "ray": frozenset({"address", "num_cpus", "env"})}


def _executor(cfg: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """``executor.name`` and its options; ``executor=ray`` needs Ray installed."""
    node = dict(cfg.get("executor") or {"name": "local"})
    name = node.pop("name", "local")
    if name not in EXECUTORS:
        raise ConfigError(f"executor={name!r} is not valid; use executor=local or executor=ray.")
    unknown = sorted(set(node) - EXECUTORS[name])
    if unknown:
        known = ", ".join(sorted(EXECUTORS[name])) or "none"
        raise ConfigError(f"executor={name} takes no option {', '.join(unknown)} (its options: {known}).")
    if name == "ray":
        _require("ray", 'executor=ray needs Ray; install the extra: pip install -e ".[ray]".')
        cpus = node.get("num_cpus", 1)
        if isinstance(cpus, bool) or not isinstance(cpus, (int, float)) or not cpus > 0:
            raise ConfigError(f"executor.num_cpus={cpus!r} is not valid; use a number > 0 (CPUs per episode).")
        env = node.get("env") or []
        if isinstance(env, str) or not all(isinstance(e, str) and e for e in env):
            raise ConfigError(f"executor.env={env!r} is not valid; use a list of variable names, e.g. "
                              "executor.env=[OPENAI_API_KEY].")
        address = node.get("address", "auto")
        if address is not None and not isinstance(address, str):
            raise ConfigError(f"executor.address={address!r} is not valid; use auto, HOST:PORT, ray://HOST:PORT or null.")
        node = {"address": address, "num_cpus": cpus, "env": list(env)}
    return name, node


def _flag(cfg: Mapping[str, Any], key: str) -> bool:
    """``+append=true`` / ``+repair=true``: a boolean."""
    value = cfg.get(key, False)
    if not isinstance(value, bool):
        raise ConfigError(f"{key}={value!r} is not valid; use +{key}=true or leave it out.")
    return value


def _refuse_unknown_keys(cfg: Mapping[str, Any]) -> None:
    unknown = sorted(set(cfg) - KNOWN_KEYS)
    if unknown:
        name = unknown[0]
        close = difflib.get_close_matches(name, sorted(KNOWN_KEYS), n=1, cutoff=0.6)
        hint = f"did you mean {close[0]}={cfg[name]!r}? " if close else ""
        raise ConfigError(
            f"unknown setting {name!r}; {hint}A key added with +{name}=... is read by nothing, so it "
            "would change nothing; `python -m roboicl_core --cfg job` lists the settings."
        )


def resolve(cfg: Mapping[str, Any], registry: Registry) -> RunSettings:
    """Check names and knobs of a plain-dict config (``OmegaConf.to_container(cfg, resolve=True)``)."""
    emb_name, emb_opts = _options(cfg.get("embodiment"))
    if not emb_name:
        raise ConfigError("no embodiment selected; pass embodiment=<name> (e.g. embodiment=franka).")
    registry.get("embodiment", emb_name)
    registered = registry.tasks_for(emb_name)  # the first one registered is the embodiment's default
    tasks = _tasks(cfg, registry, emb_name, registered[0].name if registered else None)
    emb_opts = _checked(registry, "embodiment", emb_name, emb_opts)
    chosen = _plugin_choices(cfg, registry)

    shots = _int(cfg, "shots", 0)
    j = cfg.get("blocks_per_demo", "auto")
    b = cfg.get("memory_slots", "auto")
    blocks = auto_blocks(shots) if j in ("auto", None) else j
    slots = auto_slots(shots) if b in ("auto", None) else b
    for key, value in (("blocks_per_demo", blocks), ("memory_slots", slots)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{key}={value!r} is not valid; use auto or an integer >= 1.")
    horizon, plan_rows, max_reused = _rows_per_call(cfg)
    layouts = _layouts(cfg)
    seed, video, step_limit = _run_knobs(cfg)
    command, export, tracking = _command(cfg)
    executor, executor_options = _executor(cfg)
    _refuse_unknown_keys(cfg)
    if len(set(layouts)) != len(layouts):
        raise ConfigError(f"layouts={list(layouts)} names a layout twice; each layout runs once, list it once.")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise ConfigError(f"tasks={names} names a task twice; each task runs once, list it once.")
    settings = RunSettings(
        command=command, embodiment=emb_name, embodiment_options=emb_opts, tasks=tasks, **chosen,
        shots=shots, blocks_per_demo=blocks, layouts=layouts, seed=seed,
        episode=EpisodeSettings(horizon=horizon, slots=slots, step_limit=step_limit,
                                image_cap=_int(cfg, "image_cap", 1), max_corrections=_int(cfg, "max_corrections", 0),
                                plan_rows=plan_rows, max_reused_segments=max_reused, budget=_budget(cfg.get("budget"))),
        episodes=_int(cfg, "episodes", 0 if cfg.get("repair") else 1),  # repair alone may record none
        demo_store=str(cfg.get("demo_store")), run_dir=str(cfg.get("run_dir", ".")),
        video=video, window_method=cfg.get("window_method") or "uniform", append=_flag(cfg, "append"),
        repair=_flag(cfg, "repair"), blocks_auto=j in ("auto", None), slots_auto=b in ("auto", None),
        concurrency=_int(cfg, "concurrency", 1, default=1), export=export, tracking=tracking,
        executor=executor, executor_options=executor_options,
    )
    for task in tasks:  # H resolved once per task (auto: from its step limit), plan_rows checked against it
        settings.episode_for(task)
    return settings


#: ``model.*`` knobs that limit the run's provider traffic (``ratelimit.SharedRateLimit``).
RATE_KNOBS = ("max_requests_per_minute", "max_tokens_per_minute")



__all__ = ["ConfigError", "RunSettings", "resolve", "auto_blocks", "auto_slots"]
