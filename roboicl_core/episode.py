"""One rollout: reset → observe → request → model → validate/execute → receipt → memory → repeat.

The loop is the only place that knows the order of things. It renders camera images only at
decision points, records privileged progress per step without ever putting it in a request, and
turns every kind of bad model output into a zero-step receipt the model sees in its next request.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Protocol, Sequence

from .contracts import Embodiment, EpisodeInfo, MemorySelector, ModelBackend
from .execution import ExecutionResult, Executor, parse_act
from .horizon import resolve_horizon
from .requests import Request, RequestBuilder
from .types import (
    ActCall,
    Exchange,
    Interaction,
    InvalidActionReceipt,
    ModelReply,
    Observation,
    Progress,
    TaskSpec,
    Usage,
)


class EpisodeRecorder(Protocol):
    """Receives everything an episode produces, for the run directory (``artifacts``)."""

    def request(self, index: int, request: Request) -> None: ...
    def reply(self, index: int, reply: ModelReply) -> None: ...
    def receipt(self, index: int, receipt: dict[str, Any], kind: str) -> None: ...
    def decision_frame(self, observation: Observation) -> None: ...
    def step(self, step: int, progress: Progress) -> None: ...


class NullRecorder:
    def request(self, index: int, request: Request) -> None:
        pass

    def reply(self, index: int, reply: ModelReply) -> None:
        pass

    def receipt(self, index: int, receipt: dict[str, Any], kind: str) -> None:
        pass

    def decision_frame(self, observation: Observation) -> None:
        pass

    def step(self, step: int, progress: Progress) -> None:
        pass


@dataclass(frozen=True)
class EpisodeSettings:
    horizon: int | str = "auto"
    slots: int = 25
    step_limit: int | None = None
    image_cap: int = 50
    max_corrections: int = 2
    tracking_guard: bool = True


@dataclass
class EpisodeResult:
    """Per-episode outcome and accounting (one row of ``results.json``)."""

    task: str
    category: str
    layout: int
    seed: int
    score: float
    stages: list[str]
    success: bool
    steps: int
    step_limit: int
    horizon: int
    model_calls: int
    executed_chunks: int
    rejected_calls: int
    safety_holds: int
    usage: Usage
    wall_seconds: float
    cache_hit_rates: list[float | None] = field(default_factory=list)
    cacheable_shares: list[float | None] = field(default_factory=list)
    images_per_request: list[int] = field(default_factory=list)
    prefix_breaks: int = 0
    prefix_checks: int = 0


NO_CALL_RECOVERY = (
    "No motion occurred. Reply with exactly one act tool call computed from the SAME latest observation."
)


def _no_call_notice(step: int, reason: str) -> str:
    return json.dumps(
        {
            "executed": False,
            "executed_steps": 0,
            "observation_step": step,
            "error": "no_valid_act_call",
            "detail": reason[:500],
            "recovery": NO_CALL_RECOVERY,
        }
    )


def _safety_hold_notice(start: int, reason: str) -> str:
    return json.dumps(
        {
            "type": "local_safety_hold_result",
            "executed": True,
            "executed_step_interval": [start, start + 1],
            "arm_targets": "copied from the latest observed joint state",
            "gripper_targets": "copied from the latest observed commanded state",
            "reason": reason,
            "recovery": "The rejected proposal was not executed. Replan from the observation below "
            "with smaller increments.",
        }
    )


def run_episode(
    embodiment: Embodiment,
    task: TaskSpec,
    layout: int,
    seed: int,
    model: ModelBackend,
    selector: MemorySelector,
    settings: EpisodeSettings,
    *,
    train: Any = None,
    image_cache: Any = None,
    recorder: EpisodeRecorder | None = None,
    before_act: Callable[[Any, dict], str | None] | None = None,
    episode_id: str = "",
    prefix_check: Callable[[Request, Request], bool] | None = None,
) -> EpisodeResult:
    """Run one episode of ``task`` on ``layout`` and return its result; never raises on model output."""
    rec = recorder or NullRecorder()
    t0 = time.perf_counter()
    spec = embodiment.spec.with_bounds(task.max_translation_m, task.max_rotation_rad)
    step_limit = settings.step_limit or task.step_limit
    horizon = resolve_horizon(settings.horizon, step_limit)

    calibration = None
    obs = embodiment.reset(task, layout, seed)
    if spec.head_camera:
        calibration = embodiment.calibration().get(spec.head_camera)
    builder = RequestBuilder(
        spec,
        task,
        horizon,
        train=train,
        runtime_calibration=calibration,
        selector=selector,
        slots=settings.slots,
        max_steps=step_limit,
        image_cap=settings.image_cap,
        image_cache=image_cache,
    )
    builder.check_budget()
    model.start_episode(
        EpisodeInfo(task, spec, horizon, layout, seed, episode_id, embodiment=embodiment)
    )
    executor = Executor(
        embodiment, spec, horizon, tracking_guard=settings.tracking_guard, before_act=before_act
    )

    progress = embodiment.progress()
    rec.step(obs.step, progress)
    rec.decision_frame(obs)

    def should_stop(step: int) -> bool:
        nonlocal progress
        progress = embodiment.progress()
        rec.step(step, progress)
        return progress.success or step >= step_limit

    interactions: list[Interaction] = []
    tail: list[Exchange | str] = []
    pending: list[Exchange] = []  # zero-step exchanges from the current observation
    corrections = 0
    usage = Usage()
    calls = executed_chunks = rejected = holds = 0
    hit_rates: list[float | None] = []
    shares: list[float | None] = []
    images: list[int] = []
    prev_request: Request | None = None
    prefix_checks = prefix_breaks = 0

    def commit(result: ExecutionResult, exchanges: Sequence[Exchange], note: str,
               predicted: int, hold: bool = False, notices: tuple[str, ...] = ()) -> None:
        nonlocal obs
        new_obs = embodiment.observe(render=True)
        interactions.append(
            Interaction(
                start_step=obs.step,
                end_step=new_obs.step,
                exchanges=tuple(exchanges),
                start_observation=obs,
                end_observation=new_obs,
                execution_note=note,
                predicted_steps=predicted,
                executed_steps=result.receipt.executed_steps,
                controller_interrupted=result.interrupted,
                local_safety_hold=hold,
                notices=notices,
            )
        )
        rec.decision_frame(new_obs)
        obs = new_obs

    while obs.step < step_limit and not progress.success:
        request = builder.build(interactions, obs, tail)
        if prefix_check is not None and prev_request is not None:
            prefix_checks += 1
            prefix_breaks += 0 if prefix_check(prev_request, request) else 1
        prev_request = request
        rec.request(calls, request)
        images.append(request.image_count)
        shares.append(getattr(request, "cacheable_share", None))
        reply = model.propose(request)
        rec.reply(calls, reply)
        usage += reply.usage
        hit_rates.append(reply.usage.cache_hit_rate)
        index = calls
        calls += 1

        executed = False
        if reply.call is None:
            notice = _no_call_notice(obs.step, reply.error or "the reply held no act tool call")
            tail.append(notice)
            rec.receipt(index, json.loads(notice), "no_call")
            rejected += 1
        else:
            call: ActCall = reply.call
            parsed = parse_act(call.arguments, spec, horizon, obs.step)
            if isinstance(parsed, InvalidActionReceipt):
                exchange = Exchange(call, parsed.to_json())
                tail.append(exchange)
                pending.append(exchange)
                rec.receipt(index, exchange.receipt, "invalid")
                rejected += 1
            else:
                chunk = replace(parsed, call_id=call.call_id)
                result = executor.execute(
                    chunk, obs, max_steps=step_limit - obs.step, should_stop=should_stop
                )
                exchange = Exchange(call, result.receipt.to_json())
                rec.receipt(index, exchange.receipt, "execution")
                if result.receipt.executed_steps > 0:
                    commit(result, [*pending, exchange], chunk.note, len(chunk.rows),
                           notices=tuple(t for t in tail if isinstance(t, str)))
                    executed_chunks += 1
                    executed = True
                else:
                    tail.append(exchange)
                    pending.append(exchange)
                    rejected += 1

        if executed:
            tail, pending, corrections = [], [], 0
            continue
        corrections += 1
        if corrections > settings.max_corrections:
            reason = (
                f"{corrections} consecutive proposals from observation step {obs.step} executed no "
                f"motion; the limit is {settings.max_corrections} corrections."
            )
            hold_result = executor.safety_hold(obs)
            notice = _safety_hold_notice(obs.step, reason)
            rec.receipt(index, json.loads(notice), "safety_hold")
            commit(hold_result, pending, "local safety hold", 1, hold=True,
                   notices=(*[t for t in tail if isinstance(t, str)], notice))
            should_stop(obs.step)
            holds += 1
            tail, pending, corrections = [], [], 0

    progress = embodiment.progress()
    return EpisodeResult(
        task=task.name,
        category=task.category,
        layout=layout,
        seed=seed,
        score=progress.score,
        stages=list(progress.stages),
        success=progress.success,
        steps=obs.step,
        step_limit=step_limit,
        horizon=horizon,
        model_calls=calls,
        executed_chunks=executed_chunks,
        rejected_calls=rejected,
        safety_holds=holds,
        usage=usage,
        wall_seconds=time.perf_counter() - t0,
        cache_hit_rates=hit_rates,
        cacheable_shares=shares,
        images_per_request=images,
        prefix_breaks=prefix_breaks,
        prefix_checks=prefix_checks,
    )
