"""The suite runner: tasks x layouts for one embodiment, model and context setting; resumable.

Each finished episode is appended to ``results.jsonl`` (one fsynced line) before the next starts,
so an interrupted run loses at most the episode in flight; rerunning the same command in the same
run directory skips every episode already recorded with the same settings fingerprint. Each row and
``settings.json`` state the settings as the run resolved them (J, B, H, P, window method,
demonstrations; :func:`resolved_settings`), which is what every report shows.

``budget.run_max_cost_usd`` is checked before the first episode and after each one: once the run
directory's finished episodes (of the current fingerprint) have spent it, the suite stops with
:class:`~roboicl_core.budget.RunBudgetReached`. Budgets are not in the fingerprint, so a rerun with a
higher budget resumes.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from . import plugins
from .artifacts import (
    EpisodeArtifacts,
    RunDirectoryError,
    append_jsonl,
    atomic_write_json,
    provenance,
    read_jsonl,
    run_directory_lock,
)
from .budget import RunBudgetReached, run_cost
from .contracts import Embodiment, EpisodeContext, MemorySelector, ModelBackend, Privileged
from .demo_store import DemoStore, ensure_demonstrations
from .episode import EpisodeResult, run_episode
from .report import SETTINGS_JSON, task_settings
from .results import REQUESTED_KEYS, ResultsRow
from .settings import RunSettings
from .types import TaskSpec

RESULTS_JSONL = "results.jsonl"

log = logging.getLogger("roboicl")


def fingerprint(settings: RunSettings) -> str:
    """Hash of every setting that changes what an episode does (not where it is written).

    Budgets (``settings.episode.budget``) are left out on purpose: raising one must resume the run, not
    start it over.
    """
    keys = {
        "embodiment": settings.embodiment, "embodiment_options": settings.embodiment_options,
        "model": settings.model, "model_options": settings.model_options,
        "memory": settings.memory, "memory_options": settings.memory_options,
        "gate": settings.gate, "gate_options": settings.gate_options, "shots": settings.shots,
        "blocks_per_demo": settings.blocks_per_demo, "memory_slots": settings.episode.slots,
        "horizon": settings.episode.horizon, "image_cap": settings.episode.image_cap,
        "max_corrections": settings.episode.max_corrections, "step_limit": settings.episode.step_limit,
    }
    # Only when set, so runs from before action reuse keep their fingerprints (and resume).
    if settings.episode.plan_rows is not None:
        keys["plan_rows"] = settings.episode.plan_rows
    if settings.episode.max_reused_segments is not None:
        keys["max_reused_segments"] = settings.episode.max_reused_segments
    if settings.shots and settings.demos != "store":
        keys["demos"], keys["demos_options"] = settings.demos, settings.demos_options
    if settings.shots and settings.window_method != "uniform":
        keys["window_method"] = settings.window_method
    return hashlib.sha256(json.dumps(keys, sort_keys=True, default=str).encode()).hexdigest()[:16]


def episode_key(task: str, layout: int, shots: int, seed: int) -> str:
    return f"{task}-layout{layout}-k{shots}-seed{seed}"


def resolved_settings(result: EpisodeResult, settings: RunSettings, train: Any = None) -> dict[str, Any]:
    """What the episode ran with: J, B, H, P, the window method and the demonstrations (their source ids).

    J and the window method are read from the TRAIN bundle the requests were built from (``blocks_per_demo=auto``
    lowers J to what a short demonstration holds; a task with ``terminal_fallback`` selects its windows by
    that rule), H and P from the episode. Where the configuration asked for something else (``auto``, or a
    value the run corrected), the request is kept as ``<key>_requested``.
    """
    shots = settings.shots
    if train is not None:
        blocks = max(len(e.starts) for e in train.episodes)
        method, demos = train.method, [e.source_id for e in train.episodes]
    else:
        blocks, method, demos = (settings.blocks_per_demo if shots else 0), None, []
    resolved: dict[str, Any] = {
        "blocks_per_demo": blocks, "memory_slots": settings.episode.slots, "horizon": result.horizon,
        "plan_rows": result.plan_rows or result.horizon, "window_method": method if shots else None,
        "demonstrations": demos,
    }
    requested = requested_settings(settings)
    if settings.episode.plan_rows is None:  # P = H, as resolved
        del requested["plan_rows"]
    if not shots or method is None:  # no TRAIN: J and the window method are moot
        del requested["blocks_per_demo"], requested["window_method"]
    for key, value in requested.items():
        if value != resolved[key]:
            resolved[f"{key}_requested"] = value
    return resolved


def requested_settings(settings: RunSettings) -> dict[str, Any]:
    """J, B, H, P and the window method as the configuration asked for them (``auto`` kept as such)."""
    return {
        "blocks_per_demo": "auto" if settings.blocks_auto else settings.blocks_per_demo,
        "memory_slots": "auto" if settings.slots_auto else settings.episode.slots,
        "horizon": settings.episode.horizon, "plan_rows": settings.episode.plan_rows, "window_method": settings.window_method,
    }


def result_row(result: EpisodeResult, settings: RunSettings, key: str, fp: str,
               privileged: bool, train: Any = None, *, model: str) -> dict[str, Any]:
    """The episode's ``results.jsonl`` row (a :class:`~roboicl_core.results.ResultsRow`): its outcome,
    accounting and :func:`resolved_settings` (``model``: the model's own ``label``)."""
    usage, gate = result.usage, result.gate_usage
    resolved = resolved_settings(result, settings, train)
    requested = {k: resolved.pop(k) for k in REQUESTED_KEYS if k in resolved}
    return ResultsRow(
        key=key, fingerprint=fp, task=result.task, category=result.category, layout=result.layout,
        seed=result.seed, shots=settings.shots, memory=settings.memory, gate=settings.gate, model=model,
        privileged=privileged, score=result.score, stages=result.stages, success=result.success,
        steps=result.steps, step_limit=result.step_limit, **resolved, requested=requested,
        model_calls=result.model_calls, executed_chunks=result.executed_chunks,
        rejected_calls=result.rejected_calls, safety_holds=result.safety_holds, ended_by=result.ended_by,
        budget_limit=result.budget_limit, tokens_in=usage.input_tokens, tokens_cached=usage.cached_input_tokens,
        tokens_cache_write=usage.cache_write_tokens, tokens_out=usage.output_tokens,
        tokens_reasoning=usage.reasoning_tokens, tokens_estimated=usage.estimated,
        cache_hit_rate=usage.cache_hit_rate, cost_usd=usage.cost_usd, gate_cost_usd=gate.cost_usd,
        failed_attempts=usage.failed_attempts, api_seconds=round(usage.latency_s, 4),
        wall_seconds=round(result.wall_seconds, 3), cache_hit_per_call=result.cache_hit_rates,
        cacheable_share_per_call=result.cacheable_shares, images_per_request=result.images_per_request,
        max_images_per_request=max(result.images_per_request, default=0), prefix_checks=result.prefix_checks,
        prefix_breaks=result.prefix_breaks, reused_steps=result.reused_steps, gate_calls=result.gate_calls,
        gate_approvals=result.gate_approvals, gate_seconds=round(result.gate_seconds, 4),
        gate_tokens_in=gate.input_tokens, gate_tokens_out=gate.output_tokens,
        gate_api_seconds=round(gate.latency_s, 4),
    ).as_json()


def write_run_settings(settings: RunSettings, rows: list[dict[str, Any]], fp: str, model: str) -> None:
    """``settings.json``: the run's knobs as requested and, per task run so far, as resolved (its rows).

    Reports and the sweep comparison read this file and the rows, never the configuration, so what
    they state is what the requests held.
    """
    atomic_write_json(Path(settings.run_dir) / SETTINGS_JSON, {
        "fingerprint": fp, "embodiment": settings.embodiment,
        "model": model,
        "memory": settings.memory, "gate": settings.gate, "shots": settings.shots, "seed": settings.seed,
        "layouts": list(settings.layouts), "task_names": [t.name for t in settings.tasks],
        "requested": requested_settings(settings),
        "tasks": task_settings(rows),
    })


def build_train(settings: RunSettings, task: TaskSpec, spec: Any, horizon: int,
                embodiment_factory: Callable[[], Any], progress: bool = True) -> Any:
    """The TRAIN bundle for ``task`` (recording missing demonstrations on first use)."""
    if settings.shots == 0:
        return None
    from .demos import build_train_bundle

    if settings.demos == "store":
        store = DemoStore(settings.demo_store)
        ensure_demonstrations(store, embodiment_factory, task, settings.shots, seed=settings.seed,
                              progress=progress)
        trajectories = store.load(task.embodiment, task.name, spec, settings.shots)
    else:
        trajectories = imported_demonstrations(settings, task, spec)
    method = "terminal_fallback" if task.terminal_fallback else settings.window_method
    count = settings.blocks_per_demo
    if settings.blocks_auto:
        # J=auto follows the paper (12 at K=1, 5 at K>=2) where the demonstrations are long enough;
        # a shorter one holds (N-1-H)//H + 1 non-overlapping windows ending at its last frame.
        fits = min((t.num_frames - 1 - horizon) // horizon + 1 for t in trajectories)
        if 2 <= fits < count:  # selection keeps both endpoints, so J >= 2
            log.warning("%s/%s demonstrations hold %d windows of H=%d; blocks_per_demo=auto uses %d "
                        "instead of %d", task.embodiment, task.name, fits, horizon, fits, count)
            count = fits
    return build_train_bundle(trajectories, spec, horizon, count, method=method)


def imported_demonstrations(settings: RunSettings, task: TaskSpec, spec: Any) -> list[Any]:
    """The first ``shots`` demonstrations of ``demos=<source>`` (robomimic, LeRobot), as trajectories."""
    options = {k: v for k, v in settings.demos_options.items() if v is not None}
    source = plugins.registry().get("demo_source", settings.demos)(
        spec=spec, task=task.name, embodiment=task.embodiment, count=settings.shots, **options)
    return list(source.trajectories())


def make_model(settings: RunSettings) -> Any:
    """The model backend; constructing it checks keys and options before any episode starts."""
    return plugins.registry().get("model", settings.model)(**settings.model_options)


def make_selector(settings: RunSettings) -> MemorySelector:
    """The LIVE memory selector, as configured; each episode's request builder fits it to its image room."""
    return cast(MemorySelector, plugins.registry().get("memory", settings.memory)(**settings.memory_options))


def make_gate(settings: RunSettings) -> Any:
    """The action-reuse gate (``gate=none``: pure replanning); built once, before any episode."""
    return plugins.registry().get("gate", settings.gate)(**settings.gate_options)


def check_run_directory(settings: RunSettings) -> list[dict[str, Any]]:
    """The run directory's recorded rows, or ``RunDirectoryError`` when they are of other settings."""
    run_dir = Path(settings.run_dir)
    fp = fingerprint(settings)
    recorded = read_jsonl(run_dir / RESULTS_JSONL)
    others = sorted({str(r.get("fingerprint")) for r in recorded} - {fp})
    if others:
        raise RunDirectoryError(
            f"run directory {run_dir} holds episodes of other settings (fingerprint {others[0][:12]}…, "
            f"this run {fp[:12]}…); rerun with the settings it was made with to resume, or give this run "
            f"its own directory (hydra.run.dir=...). Nothing was changed."
        )
    return recorded


def run_suite(settings: RunSettings, progress: bool = True, model: Any = None,
              gate: Any = None, locked: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Run every (task, layout) episode not yet recorded in the run directory; returns all rows.

    The directory is locked for the run (a second process on it is refused with the holder's PID)
    and belongs to one settings fingerprint: a run with other settings is refused before it touches
    the other run's files. ``locked`` runs under the lock once the directory is known to be this
    run's (the CLI writes ``config.yaml`` there).
    """
    run_dir = Path(settings.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_directory_lock(run_dir):
        if locked is not None:
            check_run_directory(settings)
            locked()
        return _run_suite(settings, progress, model, gate)


def episode_context(settings: RunSettings, task: TaskSpec, layout: int) -> EpisodeContext:
    """What the episode observers (``roboicl_episode_start`` / ``_end``) receive."""
    return EpisodeContext(task=task, layout=layout, seed=settings.seed, run_dir=str(settings.run_dir),
                          key=episode_key(task.name, layout, settings.shots, settings.seed), settings=settings)


class EpisodeRunner:
    """Runs single episodes of a suite in this process, building what they share once.

    The embodiment, model, memory selector, gate, image cache and each task's TRAIN bundle are
    made on first use and reused by later episodes (``prepare`` builds the model and the gate
    ahead, so their errors come before any episode). The sequential suite uses one runner; with
    ``concurrency`` above 1 every worker process holds its own (``roboicl_core.parallel``) and the
    driver's runner only records TRAIN.
    """

    def __init__(self, settings: RunSettings, model: Any = None, gate: Any = None,
                 progress: bool = False) -> None:
        from .images import ImageCache

        registry = plugins.registry()
        self.settings, self.progress = settings, progress
        factory = registry.get("embodiment", settings.embodiment)
        self.make_embodiment: Callable[[], Embodiment] = lambda: factory(**settings.embodiment_options)
        self._selector: MemorySelector | None
        self._model, self._gate, self._selector = model, gate, None
        self.fingerprint = fingerprint(settings)
        self.embodiment: Any = None
        self.cache = ImageCache()
        self.rate_limit = None
        if any(v is not None for v in settings.rate_limits.values()):
            from .ratelimit import SharedRateLimit

            self.rate_limit = SharedRateLimit(Path(settings.run_dir) / ".rate_limit.json",
                                              settings.rate_limits.get("max_requests_per_minute"),
                                              settings.rate_limits.get("max_tokens_per_minute"))
        self.trains: dict[str, Any] = {}
        #: Called before every file an episode writes (a worker process sets ``parallel.orphan_check``).
        self.write_check: Callable[[], None] | None = None

    @property
    def model(self) -> ModelBackend:
        """The model backend, built on first use."""
        if self._model is None:
            self._model = make_model(self.settings)
        return cast(ModelBackend, self._model)

    def prepare(self) -> None:
        """Build the model, the selector and the gate now (a missing key is refused before episodes)."""
        self._model = self.model
        if self._gate is None:
            self._gate = make_gate(self.settings)
        if self._selector is None:
            self._selector = make_selector(self.settings)

    def _before_act(self, chunk: Any, context: Any) -> str | None:
        reason = plugins.hook().roboicl_before_act(chunk=chunk, context=context)  # the first plugin's veto
        return None if reason is None else str(reason)

    def _train(self, task: TaskSpec, horizon: int) -> Any:
        if task.name not in self.trains:
            spec = None
            if self.settings.shots:
                if self.embodiment is None:
                    self.embodiment = self.make_embodiment()
                spec = self.embodiment.spec.for_task(task)
            self.trains[task.name] = build_train(self.settings, task, spec, horizon, self.make_embodiment,
                                                 self.progress)
        return self.trains[task.name]

    def run(self, task: TaskSpec, layout: int) -> dict[str, Any]:
        """One episode, its files written to the run directory; returns its ``results.jsonl`` row."""
        from .requests import prefix_is_stable

        settings = self.settings
        self.prepare()
        episode = settings.episode_for(task)
        train = self._train(task, int(episode.horizon))
        if self.embodiment is None:
            self.embodiment = self.make_embodiment()
        key = episode_key(task.name, layout, settings.shots, settings.seed)
        recorder = EpisodeArtifacts(settings.run_dir, key, self.embodiment.spec, video=settings.video,
                                     write_check=self.write_check)
        plugins.hook().roboicl_episode_start(context=episode_context(settings, task, layout))
        try:
            result = run_episode(
                self.embodiment, task, layout, settings.seed, self.model,
                cast(MemorySelector, self._selector),  # prepare() built it
                episode,
                train=train, image_cache=self.cache, recorder=recorder, before_act=self._before_act,
                episode_id=key, prefix_check=prefix_is_stable, gate=self._gate, rate_limit=self.rate_limit,
            )
        finally:
            recorder.close()
        privileged = isinstance(self._model, Privileged) and bool(self._model.privileged)
        return result_row(result, settings, key, self.fingerprint, privileged, train, model=self.model.label)

    def close(self) -> None:
        if self.embodiment is not None:
            self.embodiment.close()
            self.embodiment = None


def _run_suite(settings: RunSettings, progress: bool, model: Any, gate: Any) -> list[dict[str, Any]]:
    from tqdm import tqdm

    remote = settings.executor == "ray"
    if (remote or settings.concurrency > 1) and (model is not None or gate is not None):
        raise ValueError("concurrency > 1 and executor=ray build the model and the gate in each worker "
                         "from the settings; call run_suite with model=None and gate=None.")
    run_dir = Path(settings.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in run_dir.rglob(".*.tmp"):  # left by an atomic write that a kill interrupted
        stale.unlink(missing_ok=True)
    fp = fingerprint(settings)
    results_path = run_dir / RESULTS_JSONL
    recorded = check_run_directory(settings)
    rows = [r for r in recorded if r.get("fingerprint") == fp]
    done = {r["key"] for r in rows}
    atomic_write_json(run_dir / "provenance.json", provenance())
    runner = EpisodeRunner(settings, model, gate, progress)
    label = runner.model.label  # settings.json names the model before its first episode
    write_run_settings(settings, rows, fp, label)
    todo = [
        (task, layout)
        for task in settings.tasks
        for layout in settings.layouts
        if episode_key(task.name, layout, settings.shots, settings.seed) not in done
    ]
    cap = settings.episode.budget.run_max_cost_usd

    def check_run_budget(left: int) -> None:
        spent = run_cost(rows)
        if cap is not None and left and spent >= cap:
            raise RunBudgetReached(spent, cap, left, list(rows), str(run_dir))

    check_run_budget(len(todo))  # a resumed run that already spent its budget starts nothing
    warned: list[bool] = []
    bar = tqdm(total=len(settings.tasks) * len(settings.layouts), initial=len(done),
               desc="episodes", unit="ep", disable=not progress)

    def finished(task: TaskSpec, layout: int, row: dict[str, Any], left: int) -> None:
        append_jsonl(results_path, row)
        rows.append(row)
        write_run_settings(settings, rows, fp, label)
        plugins.hook().roboicl_episode_end(context=episode_context(settings, task, layout), result=row)
        bar.update(1)
        bar.set_postfix(mean_score=f"{sum(r['score'] for r in rows) / len(rows):.1f}")
        if settings.episode.budget.limits_cost and not warned and row["model_calls"] and row["cost_usd"] is None:
            warned.append(True)
            log.warning("roboicl: the model reported no price (litellm's price map does not know it), "
                        "so budget.max_cost_usd and budget.run_max_cost_usd count nothing for it; "
                        "budget.max_calls and budget.max_input_tokens still apply.")
        check_run_budget(left)

    try:
        if remote or (settings.concurrency > 1 and len(todo) > 1):
            # TRAIN is recorded here, once per task: local workers only read the store, Ray actors
            # receive the bundles.
            for task in dict.fromkeys(t for t, _ in todo):
                runner._train(task, int(settings.episode_for(task).horizon))
            runner.close()
            if remote:
                from .ray_executor import run_on_ray

                run_on_ray(settings, todo, runner.trains, finished, EpisodeRunner, bar)
            else:
                from .parallel import run_in_workers

                run_in_workers(settings, todo, finished, EpisodeRunner, bar)
        else:
            runner.prepare()
            for n, (task, layout) in enumerate(todo, start=1):
                finished(task, layout, runner.run(task, layout), len(todo) - n)
    finally:
        bar.close()
        runner.close()
    return rows
