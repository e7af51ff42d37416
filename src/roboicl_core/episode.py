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

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

from .budget import Budget
from .contracts import ActContext, Embodiment, EpisodeInfo, Gate, GateContext, MemorySelector, ModelBackend
from .execution import ExecutionResult, Executor
from .gates import NoGate
from .horizon import resolve_horizon
from .receipts import NoCallReceipt, SafetyHoldReceipt, gate_vote, merge_segments, replayable
from .requests import Request, RequestBuilder
from .types import (
    ActCall,
    ActionChunk,
    Exchange,
    Interaction,
    InvalidActionReceipt,
    ModelReply,
    Notice,
    Observation,
    Progress,
    TaskSpec,
    Usage,
)
from .validation import is_utf8_text, parse_act


class EpisodeRecorder(Protocol):
    """Receives everything an episode produces, for the run directory (``artifacts``)."""

    def describe(self, spec: Any, horizon: int, plan_rows: int, step_limit: int) -> None: ...
    def request(self, index: int, request: Request) -> None: ...
    def reply(self, index: int, reply: ModelReply) -> None: ...
    def receipt(self, index: int, receipt: Mapping[str, Any], kind: str) -> None: ...
    def decision_frame(self, observation: Observation) -> None: ...
    def step(self, step: int, progress: Progress) -> None: ...


class NullRecorder:
    def describe(self, spec: Any, horizon: int, plan_rows: int, step_limit: int) -> None:
        pass

    def request(self, index: int, request: Request) -> None:
        pass

    def reply(self, index: int, reply: ModelReply) -> None:
        pass

    def receipt(self, index: int, receipt: Mapping[str, Any], kind: str) -> None:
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

    def for_task(self, task: TaskSpec) -> EpisodeSettings:
        """These settings with H resolved for ``task`` (``auto``: from its step limit) and ``plan_rows >= H``
        checked; settings already resolved for it are returned as they are.

        ``settings.resolve`` calls it once per selected task (``RunSettings.episode_for`` hands on the
        result); the episode loop calls it for settings built without a run (tests, benchmarks, scripts).
        """
        horizon = resolve_horizon(self.horizon, self.step_limit or task.step_limit)
        if self.plan_rows is not None and self.plan_rows < horizon:
            raise ValueError(
                f"plan_rows={self.plan_rows} is shorter than the executed segment horizon={horizon} of task "
                f"{task.name!r} (a plan of plan_rows={self.plan_rows} is below the H rows each call executes); "
                f"set plan_rows>={horizon} (or plan_rows=null for no reuse)."
            )
        return self if self.horizon == horizon else replace(self, horizon=horizon)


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


class PlanReuse:
    """The further segments of one plan that a gate approves (``plan_rows`` above H).

    After each full, event-free segment the gate judges from proprioception, tracking and the
    plan note whether the next H rows may run without a model call; approved segments and the
    first one merge into one receipt. ``gate=none`` (or P = H) is never consulted.
    """

    def __init__(self, gate: Gate | None, executor: Executor, spec: Any, horizon: int, plan_rows: int,
                 step_limit: int, max_segments: int | None, recorder: EpisodeRecorder,
                 should_stop: Callable[[int], bool]) -> None:
        self.gate = gate
        self.consult = gate is not None and not isinstance(gate, NoGate) and plan_rows > horizon
        self.executor, self.spec, self.recorder, self.should_stop = executor, spec, recorder, should_stop
        self.horizon, self.plan_rows, self.step_limit, self.max_segments = (
            horizon, plan_rows, step_limit, max_segments)
        self.reused_steps = self.calls = self.approvals = 0
        self.seconds = 0.0
        self.usage = Usage()

    def reusable(self, seg: ExecutionResult) -> bool:
        """A segment after which the gate may be asked: full, event-free, episode not over."""
        r = seg.receipt
        return (
            r.executed_steps == self.horizon
            and r.dispatched_steps == self.horizon
            and not r.controller_events
            and not (seg.interrupted or seg.rejected or seg.terminal)
            and seg.observation.step < self.step_limit
        )

    def _context(self, chunk: ActionChunk, first: ExecutionResult, seg: ExecutionResult, offset: int,
                 segment_index: int, reused: int) -> GateContext:
        return GateContext(
            state=seg.observation.state,
            latest_tracking=seg.receipt.latest_tracking,
            controller_events=[e.to_json() for e in seg.receipt.controller_events or []],
            execution_note=chunk.note,
            remaining_rows=chunk.rows[offset:].copy(),
            segment_length=self.horizon,
            executed_rows=chunk.rows[:offset].copy(),
            step=seg.observation.step,
            step_limit=self.step_limit,
            arm_names=self.spec.arm_names,
            plan_rows=self.plan_rows,
            segment_index=segment_index,
            reused_steps=reused,
            plan_start_step=first.receipt.start_step,
            max_translation_m=self.spec.max_translation_m,
            max_rotation_rad=self.spec.max_rotation_rad,
            segment_tracking=[s.tracking for s in seg.steps],
        )

    def _more(self, segments: list[ExecutionResult], offset: int) -> bool:
        cap = self.max_segments
        return (self.consult and offset < self.plan_rows and self.reusable(segments[-1])
                and (cap is None or len(segments) - 1 < cap))

    def run(self, chunk: ActionChunk, first: ExecutionResult, index: int) -> ExecutionResult:
        """Ask the gate after each reusable segment; run approved segments from the same plan."""
        segments, offsets = [first], [0]
        votes: list[dict[str, Any]] = []
        offset, reused = first.receipt.executed_steps, 0
        while self._more(segments, offset):
            seg = segments[-1]
            assert self.gate is not None
            g0 = time.perf_counter()
            judgment = self.gate.judge(self._context(chunk, first, seg, offset, len(segments), reused))
            self.seconds += time.perf_counter() - g0
            self.calls += 1
            if judgment.usage is not None:
                self.usage += judgment.usage
            vote = gate_vote(seg.observation.step, judgment)
            votes.append(vote)
            self.recorder.receipt(index, {"type": "gate_vote", **vote}, "gate_vote")
            if not judgment.approve:
                break
            self.approvals += 1
            nxt = self.executor.execute(
                ActionChunk(rows=chunk.rows[offset:], note=chunk.note, call_id=chunk.call_id),
                seg.observation, max_steps=self.step_limit - seg.observation.step,
                should_stop=self.should_stop,
            )
            segments.append(nxt)
            offsets.append(offset)
            offset += nxt.receipt.executed_steps
            reused += nxt.receipt.executed_steps
        self.reused_steps += reused
        return merge_segments(self.spec, segments, offsets, self.plan_rows, reused, votes)


@dataclass
class _Tally:
    """What an episode counts as it runs (the accounting half of ``EpisodeResult``)."""

    calls: int = 0
    executed_chunks: int = 0
    rejected: int = 0
    holds: int = 0
    corrections: int = 0
    """Consecutive proposals from the current observation that moved nothing."""
    refusals: int = 0
    """Consecutive model calls that moved nothing (safety holds do not reset it)."""
    prefix_checks: int = 0
    prefix_breaks: int = 0
    usage: Usage = field(default_factory=Usage)
    hit_rates: list[float | None] = field(default_factory=list)
    shares: list[float | None] = field(default_factory=list)
    images: list[int] = field(default_factory=list)


class EpisodeLoop:
    """One episode of ``task`` on ``layout``: ask, act or refuse, commit, until it ends.

    ``run`` is the loop; each step of it is one method: ``_ask`` builds the request and gets a
    reply, ``_act`` turns the reply into motion or a zero-step receipt, ``_hold`` is the local
    safety hold after too many refused proposals, ``_commit`` records an executed interaction.
    """

    def __init__(self, embodiment: Embodiment, task: TaskSpec, layout: int, seed: int, model: ModelBackend,
                 selector: MemorySelector, settings: EpisodeSettings, *, train: Any = None,
                 image_cache: Any = None, recorder: EpisodeRecorder | None = None,
                 before_act: Callable[[ActionChunk, ActContext], str | None] | None = None, episode_id: str = "",
                 prefix_check: Callable[[Request, Request], bool] | None = None,
                 gate: Gate | None = None, rate_limit: Any = None) -> None:
        self.t0 = time.perf_counter()
        self.embodiment, self.task, self.layout, self.seed = embodiment, task, layout, seed
        settings = settings.for_task(task)  # as resolved by settings.resolve, or resolved here
        self.model, self.selector, self.settings = model, selector, settings
        self.train, self.image_cache, self.episode_id = train, image_cache, episode_id
        self.rec: EpisodeRecorder = recorder or NullRecorder()
        self.before_act, self.prefix_check, self.gate = before_act, prefix_check, gate
        self.rate_limit = rate_limit  # ratelimit.SharedRateLimit: waits until the provider budget allows a call
        self.spec = embodiment.spec.for_task(task)
        self.step_limit = settings.step_limit or task.step_limit
        self.horizon = int(settings.horizon)
        self.plan_rows = self.horizon if settings.plan_rows is None else int(settings.plan_rows)
        self.tally = _Tally()
        self.interactions: list[Interaction] = []
        self.tail: list[Exchange | NoCallReceipt] = []
        self.pending: list[Exchange] = []  # zero-step exchanges from the current observation
        self.prev_request: Request | None = None
        self.built_on: Observation | None = None  # the current view of the latest request
        self.ended_by: str | None = None
        self.budget_limit: str | None = None

    # ---- the loop ------------------------------------------------------------------------------

    def run(self) -> EpisodeResult:
        self._start()
        while self.obs.step < self.step_limit and not self.progress.success:
            self.budget_limit = self.settings.budget.episode_limit(self.tally.calls, self._spent())
            if self.budget_limit is not None:  # before the call: nothing more is spent
                self.ended_by = "budget"
                break
            index = self.tally.calls
            if self._act(self._ask(), index):
                self.tail, self.pending, self.tally.corrections, self.tally.refusals = [], [], 0, 0
                continue
            self.tally.corrections += 1
            self.tally.refusals += 1
            if self.tally.corrections > self.settings.max_corrections:
                self._hold(index)
            limit = self.settings.budget.max_consecutive_refusals
            if limit is not None and self.tally.refusals >= limit:
                self.ended_by, self.budget_limit = "refusals", "budget.max_consecutive_refusals"
                break
        return self._result()

    # ---- its steps -----------------------------------------------------------------------------

    def _start(self) -> None:
        """Reset the scene, build the request builder, executor and plan reuse; first frame."""
        calibration = None
        self.obs = self.embodiment.reset(self.task, self.layout, self.seed)
        if self.spec.head_camera:
            calibration = self.embodiment.calibration().get(self.spec.head_camera)
        self.builder = RequestBuilder(
            self.spec, self.task, self.horizon, train=self.train, runtime_calibration=calibration,
            selector=self.selector, slots=self.settings.slots, max_steps=self.step_limit,
            image_cap=self.settings.image_cap, image_cache=self.image_cache,
            plan_rows=None if self.plan_rows == self.horizon else self.plan_rows,
        )
        self.builder.check_budget()
        # A backend's horizon is the rows it must predict per call: the plan, not the segment.
        self.model.start_episode(EpisodeInfo(self.task, self.spec, self.plan_rows, self.layout, self.seed,
                                             self.episode_id, embodiment=self.embodiment))
        self.executor = Executor(self.embodiment, self.spec, self.horizon,
                                 tracking_guard=self.settings.tracking_guard, before_act=self.before_act)
        self.reuse = PlanReuse(self.gate, self.executor, self.spec, self.horizon, self.plan_rows,
                               self.step_limit, self.settings.max_reused_segments, self.rec,
                               self._should_stop)
        self.rec.describe(self.spec, self.horizon, self.plan_rows, self.step_limit)
        self.progress = self.embodiment.progress()
        self.rec.step(self.obs.step, self.progress)
        self.rec.decision_frame(self.obs)

    def _should_stop(self, step: int) -> bool:
        self.progress = self.embodiment.progress()
        self.rec.step(step, self.progress)
        return self.progress.success or step >= self.step_limit

    def _spent(self) -> Usage:
        spent = Usage()
        spent += self.tally.usage
        spent += self.reuse.usage
        return spent

    def _ask(self) -> ModelReply:
        """Build the request at the current observation, send it, record both sides."""
        t = self.tally
        request = self.builder.build(self.interactions, self.obs, self.tail)
        self.built_on = self.obs
        if self.prefix_check is not None and self.prev_request is not None:
            t.prefix_checks += 1
            t.prefix_breaks += 0 if self.prefix_check(self.prev_request, request) else 1
        self.prev_request = request
        self.rec.request(t.calls, request)
        t.images.append(request.image_count)
        t.shares.append(request.cacheable_share)
        if self.rate_limit is not None:
            self.rate_limit.acquire(request.estimated_tokens)
        reply = self.model.propose(request)
        self.rec.reply(t.calls, reply)
        t.usage += reply.usage
        t.hit_rates.append(reply.usage.cache_hit_rate)
        t.calls += 1
        if reply.call is not None and isinstance(reply.call.arguments, str) \
                and not is_utf8_text(reply.call.arguments):
            # Echoing these arguments back (as every rejected call is) would make the next request
            # impossible to encode, so the call is refused as a whole, like a reply without one.
            reply = replace(reply, call=None, error=(
                "the act call's arguments hold a lone UTF-16 surrogate, which is not text; send plain "
                "UTF-8 JSON"))
        return reply

    def _act(self, reply: ModelReply, index: int) -> bool:
        """Execute the reply's act call, or turn it into a zero-step receipt; True when it moved."""
        if reply.call is None:
            notice = NoCallReceipt(self.obs.step, reply.error or "the reply held no act tool call")
            self.tail.append(notice)
            self.rec.receipt(index, notice.to_json(), "no_call")
            self.tally.rejected += 1
            return False
        call: ActCall = reply.call
        parsed = parse_act(call.arguments, self.spec, self.plan_rows, self.obs.step)
        if isinstance(parsed, InvalidActionReceipt):
            self._refuse(Exchange(replayable(call), parsed.to_json()), index, "invalid")
            return False
        chunk = replace(parsed, call_id=call.call_id)
        result = self.executor.execute(chunk, self.obs, max_steps=self.step_limit - self.obs.step,
                                       should_stop=self._should_stop)
        if result.receipt.executed_steps > 0:
            result = self.reuse.run(chunk, result, index)
        exchange = Exchange(call, result.receipt.to_json())
        if result.receipt.executed_steps == 0:
            self._refuse(exchange, index, "execution")
            return False
        self.rec.receipt(index, exchange.receipt, "execution")
        self._commit(result, [*self.pending, exchange], chunk.note, len(chunk.rows),
                     notices=tuple(t for t in self.tail if isinstance(t, NoCallReceipt)))
        self.tally.executed_chunks += 1
        return True

    def _refuse(self, exchange: Exchange, index: int, kind: str) -> None:
        """A call that moved nothing: the model sees it and its receipt in the next request."""
        self.rec.receipt(index, exchange.receipt, kind)
        self.tail.append(exchange)
        self.pending.append(exchange)
        self.tally.rejected += 1

    def _hold(self, index: int) -> None:
        """Too many refused proposals: hold still for one step and say why, then start over."""
        reason = (
            f"{self.tally.corrections} consecutive proposals from observation step {self.obs.step} "
            f"executed no motion; the limit is {self.settings.max_corrections} corrections."
        )
        hold_result = self.executor.safety_hold(self.obs)
        hold = SafetyHoldReceipt.after(self.obs.step, reason,
                                       [t.receipt if isinstance(t, Exchange) else t.to_json() for t in self.tail])
        self.rec.receipt(index, hold.to_json(), "safety_hold")
        self._commit(hold_result, self.pending, "local safety hold", 1, hold=True,
                     notices=(*[t for t in self.tail if isinstance(t, NoCallReceipt)], hold))
        self._should_stop(self.obs.step)
        self.tally.holds += 1
        self.tail, self.pending, self.tally.corrections = [], [], 0

    def _commit(self, result: ExecutionResult, exchanges: Sequence[Exchange], note: str,
                predicted: int, hold: bool = False, notices: tuple[Notice, ...] = ()) -> None:
        new_obs = self.embodiment.observe(render=True)
        self.interactions.append(
            Interaction(
                start_step=self.obs.step,
                end_step=new_obs.step,
                exchanges=tuple(exchanges),
                start_observation=self.obs,
                end_observation=new_obs,
                execution_note=note,
                predicted_steps=predicted,
                executed_steps=result.receipt.executed_steps,
                controller_interrupted=result.interrupted,
                local_safety_hold=hold,
                notices=notices,
            )
        )
        self.rec.decision_frame(new_obs)
        # The request builder memoises every observation it encoded (per object), so the frames of
        # a view a request was built on are never read again; dropping them keeps memory flat over
        # long episodes (benchmarks/bench_memory.py). A view executed through without a request
        # (a gate-approved segment) keeps its frames: a later request may still encode them.
        if self.obs is self.built_on and isinstance(self.obs.images, dict):
            self.obs.images.clear()
        self.obs = new_obs

    def _result(self) -> EpisodeResult:
        progress = self.embodiment.progress()
        ended_by = self.ended_by or ("success" if progress.success else "step_limit")
        t, reuse = self.tally, self.reuse
        return EpisodeResult(
            task=self.task.name, category=self.task.category, layout=self.layout, seed=self.seed,
            score=progress.score, stages=list(progress.stages), success=progress.success,
            steps=self.obs.step, step_limit=self.step_limit, horizon=self.horizon,
            model_calls=t.calls, executed_chunks=t.executed_chunks, rejected_calls=t.rejected,
            safety_holds=t.holds, usage=t.usage, wall_seconds=time.perf_counter() - self.t0,
            cache_hit_rates=t.hit_rates, cacheable_shares=t.shares, images_per_request=t.images,
            prefix_breaks=t.prefix_breaks, prefix_checks=t.prefix_checks, plan_rows=self.plan_rows,
            reused_steps=reuse.reused_steps, gate_calls=reuse.calls, gate_approvals=reuse.approvals,
            gate_seconds=reuse.seconds, gate_usage=reuse.usage, ended_by=ended_by,
            budget_limit=self.budget_limit,
        )


def run_episode(
    embodiment: Embodiment,
    task: TaskSpec,
    layout: int,
    seed: int,
    model: ModelBackend,
    selector: MemorySelector,
    settings: EpisodeSettings,
    **options: Any,
) -> EpisodeResult:
    """Run one episode of ``task`` on ``layout`` and return its result; never raises on model output.

    ``options`` are ``EpisodeLoop``'s: ``train``, ``image_cache``, ``recorder``, ``before_act``,
    ``episode_id``, ``prefix_check``, ``rate_limit`` and ``gate`` (with ``settings.plan_rows`` above H it may approve
    running the next segment of the current plan without a model call; ``None`` or ``gate=none``
    replans after every segment).
    """
    return EpisodeLoop(embodiment, task, layout, seed, model, selector, settings, **options).run()


__all__ = [
    "ENDED_BY",
    "EpisodeLoop",
    "EpisodeRecorder",
    "EpisodeResult",
    "EpisodeSettings",
    "NullRecorder",
    "PlanReuse",
    "run_episode",
]
