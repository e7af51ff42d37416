"""One rollout: reset → observe → request → model → validate/execute → receipt → memory → repeat.

The loop is the only place that knows the order of things. It renders camera images only at
decision points, records privileged progress per step without ever putting it in a request, and
turns every kind of bad model output into a zero-step receipt the model sees in its next request.

Action reuse: with ``plan_rows`` P above the horizon H the model predicts P rows and H of them run per
segment. After a full, event-free segment an optional gate judges from proprioception, tracking and
the plan note (never RGB) whether the next H rows of the same plan may run without a model call.
Approved segments extend the same interaction: one act call, one merged receipt, one memory record.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Protocol, Sequence

from .budget import Budget
from .contracts import Embodiment, EpisodeInfo, Gate, GateContext, MemorySelector, ModelBackend
from .execution import ExecutionResult, Executor, is_utf8_text, parse_act, refusal_summary
from .gates import NoGate
from .grammar import command_json, ledger_sha256
from .horizon import resolve_horizon
from .requests import Request, RequestBuilder
from .types import (
    ActCall,
    ActionChunk,
    ExecutionReceipt,
    Exchange,
    GateJudgment,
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
    plan_rows: int | None = None
    """Rows predicted per act call (``None``: H); H run per segment, a gate may approve more."""
    max_reused_segments: int | None = None
    """Most gate-approved segments per plan (``None``: as many as the plan holds)."""
    budget: Budget = field(default_factory=Budget)
    """Per-episode limits (calls, input tokens, cost, consecutive refusals); unlimited by default."""


#: How an episode can end (``EpisodeResult.ended_by``).
ENDED_BY = ("success", "step_limit", "budget", "refusals")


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
    plan_rows: int = 0
    """Rows predicted per act call (P); equals ``horizon`` without action reuse."""
    reused_steps: int = 0
    """Executed steps that came from gate-approved segments (no model call of their own)."""
    gate_calls: int = 0
    gate_approvals: int = 0
    gate_seconds: float = 0.0
    """Wall time spent inside ``gate.judge`` (the gate-call overhead)."""
    gate_usage: Usage = field(default_factory=Usage)
    """Tokens and latency of a model-backed gate (from ``GateJudgment.usage``)."""
    ended_by: str = "step_limit"
    """``success``, ``step_limit``, ``budget`` (a per-episode budget) or ``refusals``."""
    budget_limit: str | None = None
    """The knob that ended the episode (``budget.max_calls``, ...); ``None`` unless a budget did."""


#: Longest gate reason kept in a receipt's ``gate_votes`` (a model-backed gate may write paragraphs).
VOTE_REASON_CHARS = 200


def _vote(step: int, judgment: GateJudgment) -> dict[str, Any]:
    return {
        "step": step,
        "approve": bool(judgment.approve),
        "probability": round(float(judgment.probability), 4),
        "reason": str(judgment.reason)[:VOTE_REASON_CHARS],
    }


def _merge_segments(spec: Any, segments: Sequence[ExecutionResult], offsets: Sequence[int],
                    predicted: int, reused: int, votes: list[dict[str, Any]]) -> ExecutionResult:
    """One receipt for a plan executed in several segments, as if it were one chunk.

    Row indices in controller events are shifted to the plan's rows, so the model reads them
    against the act call it sent.
    """
    if len(segments) == 1 and not votes:
        return segments[0]
    first, last = segments[0], segments[-1]
    steps = [s for seg in segments for s in seg.steps]
    events: list[dict[str, Any]] = []
    for seg, offset in zip(segments, offsets):
        for event in seg.receipt.controller_events or []:
            event = dict(event)
            if offset and isinstance(event.get("action_index"), int):
                event["action_index"] += offset
            events.append(event)
    ledger = [{"step": s.step, "command": command_json(spec, s.commands)} for s in steps]
    start = first.receipt.start_step
    receipt = ExecutionReceipt(
        start_step=start,
        end_step=start + len(steps),
        predicted_steps=predicted,
        dispatched_steps=sum(seg.receipt.dispatched_steps for seg in segments),
        executed_steps=len(steps),
        ledger_sha256=ledger_sha256(ledger),
        last_submitted_command=ledger[-1]["command"] if ledger else {},
        latest_tracking=steps[-1].tracking if steps else {},
        controller_events=events,
        sampled_steps=[start + len(steps)],
        terminal=False,
        reused_steps=reused,
        gate_votes=votes,
    )
    return ExecutionResult(receipt=receipt, observation=last.observation, steps=steps,
                           interrupted=last.interrupted, rejected=last.rejected, terminal=last.terminal)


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


def _notice_json(text: str) -> Mapping[str, Any]:
    try:
        doc = json.loads(text)
    except ValueError:
        return {"error": "notice", "detail": text}
    return doc if isinstance(doc, dict) else {"error": "notice", "detail": text}


def _safety_hold_notice(start: int, reason: str, refused: Sequence[Mapping[str, Any]] = ()) -> str:
    """The hold's receipt: the arm is holding, and in one line why each refused plan failed."""
    why = "; ".join(f"call {i + 1}: {refusal_summary(r)}" for i, r in enumerate(refused))
    return json.dumps(
        {
            "type": "local_safety_hold_result",
            "executed": True,
            "executed_step_interval": [start, start + 1],
            "arm_targets": "copied from the latest observed joint state",
            "gripper_targets": "copied from the latest observed commanded state",
            "reason": reason,
            "summary": f"The arm is holding still for one step after {len(refused) or 'repeated'} refused "
            f"proposals from step {start}" + (f": {why}." if why else "."),
            "recovery": "The rejected proposals were not executed. Replan from the observation below "
            "with smaller increments, inside the stated bounds and workspace.",
        }
    )


MAX_REPLAYED_ARGUMENTS = 4000
"""Longest invalid ``act`` argument string replayed verbatim in later requests (characters)."""


def _replayable(call: ActCall) -> ActCall:
    """The call as later requests show it: an oversized invalid payload is cut to a marked excerpt.

    The model still sees what it sent and why it was refused, without re-sending megabytes on
    every correction; the full reply stays in the run directory (``replies/NNNN.json``).
    """
    if len(call.arguments) <= MAX_REPLAYED_ARGUMENTS:
        return call
    excerpt = json.dumps({
        "truncated_invalid_arguments": call.arguments[: MAX_REPLAYED_ARGUMENTS // 2],
        "original_length_chars": len(call.arguments),
    })
    return replace(call, arguments=excerpt)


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
    gate: Gate | None = None,
) -> EpisodeResult:
    """Run one episode of ``task`` on ``layout`` and return its result; never raises on model output.

    ``gate`` (with ``settings.plan_rows`` above H) may approve running the next segment of the
    current plan without a model call; ``None`` or ``gate=none`` replans after every segment.
    """
    rec = recorder or NullRecorder()
    t0 = time.perf_counter()
    spec = embodiment.spec.with_bounds(task.max_translation_m, task.max_rotation_rad)
    step_limit = settings.step_limit or task.step_limit
    horizon = resolve_horizon(settings.horizon, step_limit)
    plan_rows = horizon if settings.plan_rows is None else int(settings.plan_rows)
    if plan_rows < horizon:
        raise ValueError(
            f"plan_rows={plan_rows} is below the executed segment length H={horizon}; set "
            f"plan_rows >= {horizon} or plan_rows=null."
        )
    # gate=none is never consulted, so pure replanning records no votes and no gate time.
    consult = gate is not None and not isinstance(gate, NoGate) and plan_rows > horizon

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
        plan_rows=None if plan_rows == horizon else plan_rows,
    )
    builder.check_budget()
    # A backend's horizon is the rows it must predict per call: the plan, not the segment.
    model.start_episode(
        EpisodeInfo(task, spec, plan_rows, layout, seed, episode_id, embodiment=embodiment)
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
    built_on: Observation | None = None  # the current view of the latest request
    prefix_checks = prefix_breaks = 0
    reused_total = gate_calls = gate_approvals = 0
    gate_seconds = 0.0
    gate_usage = Usage()
    budget = settings.budget
    refusals = 0  # consecutive model calls that moved nothing (safety holds do not reset it)
    ended_by: str | None = None
    budget_limit: str | None = None

    def reusable(seg: ExecutionResult) -> bool:
        """A segment after which the gate may be asked: full, event-free, episode not over."""
        r = seg.receipt
        return (
            r.executed_steps == horizon
            and r.dispatched_steps == horizon
            and not r.controller_events
            and not (seg.interrupted or seg.rejected or seg.terminal)
            and seg.observation.step < step_limit
        )

    def run_plan(chunk: ActionChunk, first: ExecutionResult, index: int) -> ExecutionResult:
        """Ask the gate after each reusable segment; run approved segments from the same plan."""
        nonlocal reused_total, gate_calls, gate_approvals, gate_seconds, gate_usage
        segments, offsets = [first], [0]
        votes: list[dict[str, Any]] = []
        offset = first.receipt.executed_steps
        reused = 0
        cap = settings.max_reused_segments
        while (consult and offset < plan_rows and reusable(segments[-1])
               and (cap is None or len(segments) - 1 < cap)):
            seg = segments[-1]
            context = GateContext(
                state=seg.observation.state,
                latest_tracking=seg.receipt.latest_tracking,
                controller_events=list(seg.receipt.controller_events or []),
                execution_note=chunk.note,
                remaining_rows=chunk.rows[offset:].copy(),
                segment_length=horizon,
                executed_rows=chunk.rows[:offset].copy(),
                step=seg.observation.step,
                step_limit=step_limit,
                extra={
                    "arm_names": spec.arm_names,
                    "plan_rows": plan_rows,
                    "segment_index": len(segments),
                    "reused_steps": reused,
                    "plan_start_step": first.receipt.start_step,
                    "max_translation_m": spec.max_translation_m,
                    "max_rotation_rad": spec.max_rotation_rad,
                    "segment_tracking": [s.tracking for s in seg.steps],
                },
            )
            g0 = time.perf_counter()
            judgment = gate.judge(context)
            gate_seconds += time.perf_counter() - g0
            gate_calls += 1
            if judgment.usage is not None:
                gate_usage += judgment.usage
            vote = _vote(seg.observation.step, judgment)
            votes.append(vote)
            rec.receipt(index, {"type": "gate_vote", **vote}, "gate_vote")
            if not judgment.approve:
                break
            gate_approvals += 1
            nxt = executor.execute(
                ActionChunk(rows=chunk.rows[offset:], note=chunk.note, call_id=chunk.call_id),
                seg.observation, max_steps=step_limit - seg.observation.step, should_stop=should_stop,
            )
            segments.append(nxt)
            offsets.append(offset)
            offset += nxt.receipt.executed_steps
            reused += nxt.receipt.executed_steps
        reused_total += reused
        return _merge_segments(spec, segments, offsets, plan_rows, reused, votes)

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
        # The request builder memoises every observation it encoded (per object), so the frames of
        # a view a request was built on are never read again; dropping them keeps memory flat over
        # long episodes (benchmarks/bench_memory.py). A view executed through without a request
        # (a gate-approved segment) keeps its frames: a later request may still encode them.
        if obs is built_on and isinstance(obs.images, dict):
            obs.images.clear()
        obs = new_obs

    while obs.step < step_limit and not progress.success:
        spent = Usage()
        spent += usage
        spent += gate_usage
        budget_limit = budget.episode_limit(calls, spent)
        if budget_limit is not None:  # before the call: nothing more is spent
            ended_by = "budget"
            break
        request = builder.build(interactions, obs, tail)
        built_on = obs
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
        if reply.call is not None and isinstance(reply.call.arguments, str) \
                and not is_utf8_text(reply.call.arguments):
            # Echoing these arguments back (as every rejected call is) would make the next request
            # impossible to encode, so the call is refused as a whole, like a reply without one.
            reply = replace(reply, call=None, error=(
                "the act call's arguments hold a lone UTF-16 surrogate, which is not text; send plain "
                "UTF-8 JSON"))
        if reply.call is None:
            notice = _no_call_notice(obs.step, reply.error or "the reply held no act tool call")
            tail.append(notice)
            rec.receipt(index, json.loads(notice), "no_call")
            rejected += 1
        else:
            call: ActCall = reply.call
            parsed = parse_act(call.arguments, spec, plan_rows, obs.step)
            if isinstance(parsed, InvalidActionReceipt):
                exchange = Exchange(_replayable(call), parsed.to_json())
                tail.append(exchange)
                pending.append(exchange)
                rec.receipt(index, exchange.receipt, "invalid")
                rejected += 1
            else:
                chunk = replace(parsed, call_id=call.call_id)
                result = executor.execute(
                    chunk, obs, max_steps=step_limit - obs.step, should_stop=should_stop
                )
                if result.receipt.executed_steps > 0:
                    result = run_plan(chunk, result, index)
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
            tail, pending, corrections, refusals = [], [], 0, 0
            continue
        corrections += 1
        refusals += 1
        if corrections > settings.max_corrections:
            reason = (
                f"{corrections} consecutive proposals from observation step {obs.step} executed no "
                f"motion; the limit is {settings.max_corrections} corrections."
            )
            hold_result = executor.safety_hold(obs)
            refused = [t.receipt if isinstance(t, Exchange) else _notice_json(t) for t in tail]
            notice = _safety_hold_notice(obs.step, reason, refused)
            rec.receipt(index, json.loads(notice), "safety_hold")
            commit(hold_result, pending, "local safety hold", 1, hold=True,
                   notices=(*[t for t in tail if isinstance(t, str)], notice))
            should_stop(obs.step)
            holds += 1
            tail, pending, corrections = [], [], 0
        if budget.max_consecutive_refusals is not None and refusals >= budget.max_consecutive_refusals:
            ended_by, budget_limit = "refusals", "budget.max_consecutive_refusals"
            break

    progress = embodiment.progress()
    if ended_by is None:
        ended_by = "success" if progress.success else "step_limit"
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
        plan_rows=plan_rows,
        reused_steps=reused_total,
        gate_calls=gate_calls,
        gate_approvals=gate_approvals,
        gate_seconds=gate_seconds,
        gate_usage=gate_usage,
        ended_by=ended_by,
        budget_limit=budget_limit,
    )
