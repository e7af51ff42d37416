"""Provider-neutral requests: instructions, the one ``act`` tool, ordered messages, cache marks.

Order of every request (the reference harness's order):

1. fixed prefix, identical for the whole episode: TASK text (+ TRAIN calibration) with the first
   TRAIN observation, the TRAIN blocks with their gaps, the end-of-reference marker, and the
   TEST_RUNTIME head-camera calibration — its last part carries a cache mark;
2. LIVE memory re-rendered from the committed interactions by the memory selector (omitted runs
   merged into one gap each; adjacent shown chunks share one boundary observation); the end
   observation of each closed anchor (a ``stable`` chunk) carries a cache mark;
3. the current observation (normally already shown as the latest chunk's end);
4. the tail: zero-step exchanges and notices from the current observation, never marked.

The image budget is checked before the first call (``check_budget``) and again on every request:
a request over the cap raises ``ImageBudgetError``; nothing is ever trimmed to fit.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from .contracts import ImageBudgeted, MemorySelector
from .demos import TrainBlock, TrainBundle, TrainObservation
from .grammar import (
    ACT,
    END_OF_REFERENCE,
    ImagePart,
    Message,
    TextPart,
    ToolCall,
    ToolResult,
    UserMessage,
    calibration_text,
    exchange_messages,
    gap_message,
    live_gap,
    live_observation_message,
    notice_message,
    observation_parts,
    omitted_chunk_entry,
    receipt_text,
    task_text,
    unrecorded_entry,
)
from .images import ImageCache
from .instructions import act_tool, instructions_text
from .memo import IdentityMemo
from .memory import check_committed, fit_to_images, gap_listing, live_image_bound
from .types import CameraCalibration, EmbodimentSpec, Exchange, Interaction, Notice, Observation, TaskSpec


class ImageBudgetError(ValueError):
    """A configuration or request that needs more images than the per-request cap."""


# --------------------------------------------------------------------------------------------------
# Serialisation shared by dumps, prefix checks and token estimates
# --------------------------------------------------------------------------------------------------


def part_json(part: TextPart | ImagePart) -> dict[str, Any]:
    if isinstance(part, TextPart):
        out: dict[str, Any] = {"type": "text", "text": part.text}
        if part.cache_mark:
            out["cache_mark"] = True
        return out
    return {
        "type": "image",
        "sha256": part.sha256,
        "bytes": len(part.jpeg),
        "detail": part.detail,
        "width": part.width,
        "height": part.height,
    }


def message_json(message: Message) -> dict[str, Any]:
    """A message with images as content addresses (the form dumps and prefix checks use)."""
    if isinstance(message, UserMessage):
        return {"role": "user", "parts": [part_json(p) for p in message.parts]}
    if isinstance(message, ToolCall):
        out: dict[str, Any] = {
            "type": "tool_call",
            "call_id": message.call_id,
            "name": message.name,
            "arguments": message.arguments,
        }
        if message.reasoning:
            out["reasoning"] = list(message.reasoning)
        return out
    if isinstance(message, ToolResult):
        return {"type": "tool_result", "call_id": message.call_id, "output": message.output}
    raise TypeError(f"not a request message: {type(message).__name__}")


def message_bytes(message: Message) -> bytes:
    """Canonical bytes of one message (sorted keys, compact), for byte-identity comparisons."""
    return json.dumps(message_json(message), sort_keys=True, separators=(",", ":"), default=str).encode()


#: Default estimated input tokens per image when its size is unknown (the reference reserves 1024).
DEFAULT_IMAGE_TOKENS = 1024


def image_tokens(part: ImagePart) -> int:
    """Estimated tokens of one image: ``width·height/750`` (Anthropic's published rule of thumb)."""
    if part.width and part.height:
        return int(math.ceil(part.width * part.height / 750))
    return DEFAULT_IMAGE_TOKENS


def message_tokens(message: Message, image_cost: int | None = None) -> int:
    """Estimated input tokens: UTF-8 text bytes / 4 plus a per-image cost."""
    if isinstance(message, UserMessage):
        n = 0.0
        for p in message.parts:
            if isinstance(p, TextPart):
                n += len(p.text.encode("utf-8")) / 4
            else:
                n += image_tokens(p) if image_cost is None else image_cost
        return int(math.ceil(n))
    if isinstance(message, ToolCall):
        extra = len(json.dumps(list(message.reasoning), default=str)) if message.reasoning else 0
        return int(math.ceil((len(message.arguments.encode("utf-8")) + len(message.call_id) + extra) / 4))
    return int(math.ceil((len(message.output.encode("utf-8")) + len(message.call_id)) / 4))


# --------------------------------------------------------------------------------------------------
# The request
# --------------------------------------------------------------------------------------------------


@dataclass
class Request:
    """One provider-neutral model request (``provider_kit`` turns it into a wire payload)."""

    instructions: str
    tool: dict[str, Any]
    messages: tuple[Message, ...]
    stable_prefix_hash: str
    image_count: int
    step: int = 0
    horizon: int = 0
    prefix_length: int = 0
    """Messages in the fixed (episode-constant) prefix."""
    meta: dict[str, Any] = field(default_factory=dict)
    """Memory bookkeeping for dumps: shown/stable interaction indices, gap count."""
    _tokens: tuple[int, int] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def mark_indices(self) -> tuple[int, ...]:
        """Indices of messages carrying a cache mark."""
        return tuple(i for i, m in enumerate(self.messages) if isinstance(m, UserMessage) and m.marked)

    @property
    def stable_length(self) -> int:
        """Messages up to and including the last cache mark (the cacheable prefix)."""
        marks = self.mark_indices
        return marks[-1] + 1 if marks else 0

    def images(self) -> list[ImagePart]:
        return [p for m in self.messages if isinstance(m, UserMessage) for p in m.parts if isinstance(p, ImagePart)]

    def token_estimate(self) -> tuple[int, int]:
        """``(cacheable, total)`` estimated input tokens; instructions and tool count as prefix."""
        if self._tokens is None:
            head = int(math.ceil((len(self.instructions.encode()) + len(json.dumps(self.tool))) / 4))
            per = [message_tokens(m) for m in self.messages]
            stable = self.stable_length
            self._tokens = (head + sum(per[:stable]), head + sum(per))
        return self._tokens

    @property
    def estimated_tokens(self) -> int:
        return self.token_estimate()[1]

    @property
    def cacheable_share(self) -> float:
        """Estimated share of input tokens inside the marked stable prefix."""
        cacheable, total = self.token_estimate()
        return cacheable / total if total else 0.0

    def to_json(self) -> dict[str, Any]:
        """The request as JSON with images as ``{"sha256", "bytes"}`` (the run directory stores each
        image once, as a content-addressed blob: ``artifacts.write_blobs``)."""
        return {
            "format": "roboicl.request.v1",
            "step": self.step,
            "horizon": self.horizon,
            "image_count": self.image_count,
            "stable_prefix_hash": self.stable_prefix_hash,
            "prefix_length": self.prefix_length,
            "stable_length": self.stable_length,
            "meta": self.meta,
            "instructions": self.instructions,
            "tool": self.tool,
            "messages": [message_json(m) for m in self.messages],
        }


# --------------------------------------------------------------------------------------------------
# Prefix stability (what a provider's prompt cache depends on)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PrefixReport:
    """Whether the next request repeats the previous one byte for byte up to its last cache mark."""

    stable: bool
    compared: int
    """Messages compared (``prev.stable_length``)."""
    first_difference: int | None = None
    """Index of the first differing message (``-1``: instructions, tool or prefix hash)."""
    detail: str = ""

    def __bool__(self) -> bool:
        return self.stable


def prefix_is_stable(prev_request: Request, next_request: Request) -> PrefixReport:
    """Compare two consecutive requests' serialised messages up to the earlier one's last mark."""
    prev, nxt = prev_request, next_request
    if prev.instructions != nxt.instructions or prev.tool != nxt.tool:
        return PrefixReport(False, 0, -1, "instructions or tool changed")
    if prev.stable_prefix_hash != nxt.stable_prefix_hash:
        return PrefixReport(False, 0, -1, "stable prefix hash changed")
    n = prev.stable_length
    if len(nxt.messages) < n:
        return PrefixReport(False, n, len(nxt.messages), f"next request has {len(nxt.messages)} messages, fewer than {n}")
    for i in range(n):
        a, b = prev.messages[i], nxt.messages[i]
        if a is b:
            continue
        if message_bytes(a) != message_bytes(b):
            return PrefixReport(False, n, i, f"message {i} differs ({type(a).__name__} vs {type(b).__name__})")
    return PrefixReport(True, n, None, f"{n} messages identical")


# --------------------------------------------------------------------------------------------------
# Image budget
# --------------------------------------------------------------------------------------------------


def _check_total(
    *, train: int, terminal: int, live: int, cap: int, shots: int, blocks: int, slots: int,
    selector: str, unbounded: bool, budgeted: bool = True,
) -> None:
    total = train + live
    if total <= cap:
        return
    extra = f", {terminal} terminal" if terminal else ""
    live_how = (
        f"selector {selector!r} is unbounded: up to {live} (two per chunk of the episode)"
        if unbounded
        else f"{live} for B={slots} with selector {selector!r}"
    )
    # J is a TRAIN setting: with no demonstrations (K=0) it neither costs images nor helps to lower.
    fix = "Lower blocks_per_demo (J) or memory_slots (B)" if shots else "Lower memory_slots (B)"
    if unbounded:
        fix += ", or use memory=anchored"
    elif not budgeted:  # counted as 2 per interaction shown + the current view; it may know it needs fewer
        fix += (f", or give selector {selector!r} the ImageBudgeted capability (max_images(slots) and "
                "with_image_budget(images), roboicl_core.contracts; docs/plugins.md) if it needs fewer")
    train_how = (f"TRAIN {train} (K={shots} demonstrations x J={blocks} windows x 2 endpoints{extra}, shared "
                 "endpoints once)" if shots else "no TRAIN images (K=0)")
    raise ImageBudgetError(
        f"requests may need {total} images but image_cap is {cap}: {train_how} + LIVE {live_how}. "
        f"{fix}; nothing is trimmed to fit."
    )


def train_images(shots: int, blocks_per_demo: int, terminal_observations: int = 0) -> int:
    """Worst-case TRAIN images: two per window (start and result) plus terminal observations."""
    return 2 * shots * blocks_per_demo + terminal_observations if shots else 0


def check_image_budget(
    *,
    shots: int,
    blocks_per_demo: int,
    slots: int,
    image_cap: int,
    terminal_observations: int = 0,
    max_shown: int | None = None,
    selector: str = "",
    unbounded: bool = False,
    live_images: int | None = None,
    budgeted: bool = True,
) -> int:
    """Config-time check of ``2·K·J + terminal + 2·B <= cap`` (before any bundle or simulator exists).

    ``max_shown`` is the selector's bound on interactions shown in full (``None``: unbounded,
    then only the TRAIN part and the current view are checked here; ``RequestBuilder`` checks
    the exact count per episode and per request). ``live_images``, when given, is the selector's
    own worst case (``memory.live_image_bound``: adjacent chunks share an endpoint image) and
    replaces ``2·max_shown``; ``budgeted``: the selector has that capability (``ImageBudgeted``), so a
    refusal does not suggest it. Returns the worst-case image count.
    """
    train = train_images(shots, blocks_per_demo, terminal_observations)
    live = live_images if live_images is not None else (1 if max_shown is None else max(1, 2 * max_shown))
    _check_total(
        train=train, terminal=terminal_observations if shots else 0, live=live, cap=image_cap,
        shots=shots, blocks=blocks_per_demo, slots=slots, selector=selector or "configured",
        unbounded=unbounded, budgeted=budgeted,
    )
    return train + live


def check_memory_budget(
    selector: MemorySelector,
    *,
    name: str,
    shots: int,
    blocks_per_demo: int,
    slots: int,
    image_cap: int,
    terminal_observations: int,
    nominal_chunks: int,
) -> int:
    """The pre-flight image-budget check of one configured selector (``name``) for one task.

    The selector is fitted to the LIVE room the worst-case TRAIN leaves (``fit_to_images``), as
    ``RequestBuilder`` fits it to its real prefix, and counted by its ``ImageBudgeted.max_images``
    when it has the capability (else two images per interaction it may show plus the current view);
    an unbounded one is counted as ``nominal_chunks`` (T/H) interactions shown. Returns the worst case.
    """
    room = image_cap - train_images(shots, blocks_per_demo, terminal_observations)
    fitted = fit_to_images(selector, room)
    shown = fitted.max_shown(slots)
    return check_image_budget(
        shots=shots, blocks_per_demo=blocks_per_demo, slots=slots, image_cap=image_cap,
        terminal_observations=terminal_observations, max_shown=nominal_chunks if shown is None else shown,
        selector=name, unbounded=shown is None,
        live_images=None if shown is None else live_image_bound(fitted, slots, shown),
        budgeted=isinstance(fitted, ImageBudgeted),
    )


# --------------------------------------------------------------------------------------------------
# The builder
# --------------------------------------------------------------------------------------------------


def _same_calibration(a: CameraCalibration, b: CameraCalibration) -> bool:
    return (
        a.camera == b.camera
        and (a.width, a.height) == (b.width, b.height)
        and np.array_equal(np.asarray(a.intrinsics), np.asarray(b.intrinsics))
        and np.array_equal(np.asarray(a.camera_to_world), np.asarray(b.camera_to_world))
    )


class RequestBuilder:
    """Builds every request of one episode; the fixed prefix is assembled once."""

    def __init__(
        self,
        spec: EmbodimentSpec,
        task: TaskSpec,
        horizon: int,
        *,
        train: TrainBundle | None,
        runtime_calibration: CameraCalibration | None,
        selector: MemorySelector,
        slots: int,
        max_steps: int,
        image_cap: int = 50,
        image_cache: ImageCache | None = None,
        plan_rows: int | None = None,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon H={horizon} is not valid; it must be >= 1.")
        if max_steps < 1:
            raise ValueError(f"step limit T={max_steps} is not valid; it must be >= 1.")
        self.spec = spec.for_task(task)
        self.task = task
        self.horizon = int(horizon)
        self.plan_rows = self.horizon if plan_rows is None else int(plan_rows)
        """Rows the act tool asks for (P >= H); H of them execute per segment."""
        self.train = train
        self.runtime_calibration = runtime_calibration
        self.selector = selector
        self.slots = int(slots)
        self.max_steps = int(max_steps)
        self.image_cap = int(image_cap)
        self.image_cache = image_cache if image_cache is not None else ImageCache()
        if train is not None:
            if train.horizon != self.horizon:
                raise ValueError(
                    f"the TRAIN bundle was cut with H={train.horizon} but this episode uses H={self.horizon}; "
                    f"rebuild the bundle with the LIVE horizon (or set horizon={train.horizon})."
                )
            if train.embodiment != self.spec.name:
                raise ValueError(
                    f"the TRAIN bundle is for embodiment {train.embodiment!r}, not {self.spec.name!r}."
                )
        self.gap_chunks = gap_listing(selector)
        """Omitted chunks each LIVE gap lists with their notes (``None``: every one); the instructions say which."""
        self.instructions = instructions_text(
            self.spec, task, self.horizon, step_limit=self.max_steps,
            train=train is not None and train.shots > 0, calibration=runtime_calibration,
            plan_rows=plan_rows, gap_chunks=self.gap_chunks,
        )
        self.tool = act_tool(self.spec, self.horizon, plan_rows)
        self.prefix: tuple[Message, ...] = self._build_prefix()
        self.prefix_images = sum(
            1 for m in self.prefix if isinstance(m, UserMessage) for p in m.parts if isinstance(p, ImagePart)
        )
        self.selector = fit_to_images(self.selector, self.image_cap - self.prefix_images)
        canonical = {
            "instructions": self.instructions,
            "tool": self.tool,
            "prefix": [message_json(m) for m in self.prefix],
        }
        self.stable_prefix_hash = hashlib.sha256(
            json.dumps(canonical, sort_keys=True, separators=(",", ":"), default=str).encode()
        ).hexdigest()
        # Each observation, exchange and marked message becomes its messages once: a later request
        # holds the very objects of the earlier one, so prefix checks compare by identity.
        self._observations: IdentityMemo[UserMessage] = IdentityMemo()
        self._exchanges: IdentityMemo[tuple[ToolCall, ToolResult]] = IdentityMemo()
        self._marked: IdentityMemo[UserMessage] = IdentityMemo()

    # ---- fixed prefix --------------------------------------------------------------------------

    def _train_calibration_texts(self) -> list[str]:
        assert self.train is not None
        cals = [(e.episode_id, e.calibration) for e in self.train.episodes if e.calibration is not None]
        if not cals:
            return []
        first = cals[0][1]
        if len(cals) == len(self.train.episodes) and all(_same_calibration(first, c) for _, c in cals):
            return [calibration_text(first, "TRAIN", applies_to="all TRAIN episodes")]
        return [
            calibration_text(c, "TRAIN", applies_to_call_id_prefix=f"train_{eid}_") for eid, c in cals
        ]

    def _build_prefix(self) -> tuple[Message, ...]:
        header: list[TextPart] = [TextPart(task_text(self.task))]
        out: list[Message] = []
        if self.train is not None and self.train.shots > 0:
            header += [TextPart(t) for t in self._train_calibration_texts()]
            pending_header: list[TextPart] | None = header
            for record in self.train.records():
                if isinstance(record, TrainObservation):
                    parts = observation_parts(
                        record.step, record.state, record.image, source="TRAIN",
                        end_of_example=record.end_of_example,
                    )
                    if pending_header is not None:
                        parts = (*pending_header, *parts)
                        pending_header = None
                    out.append(UserMessage(parts))
                elif isinstance(record, TrainBlock):
                    out.append(ToolCall(record.call_id, ACT, record.arguments))
                    out.append(ToolResult(record.call_id, receipt_text(record.receipt)))
                else:
                    out.append(gap_message(record))
            out.append(UserMessage((TextPart(END_OF_REFERENCE),)))
        else:
            out.append(UserMessage(tuple(header)))
        if self.runtime_calibration is not None:
            out.append(UserMessage((TextPart(calibration_text(self.runtime_calibration, "TEST_RUNTIME")),)))
        last = out[-1]
        assert isinstance(last, UserMessage)
        out[-1] = last.with_mark()
        return tuple(out)

    # ---- budget --------------------------------------------------------------------------------

    def budget(self) -> dict[str, int]:
        """Worst-case images per request: TRAIN prefix + LIVE memory bound."""
        nominal = math.ceil(self.max_steps / self.horizon)
        live = live_image_bound(self.selector, self.slots, nominal)
        train = self.prefix_images
        return {
            "train": train,
            "terminal": self.train.terminal_images if self.train is not None else 0,
            "live": live,
            "total": train + live,
            "cap": self.image_cap,
        }

    def check_budget(self) -> int:
        """Raise ``ImageBudgetError`` before any call if the worst case exceeds the cap."""
        b = self.budget()
        k = self.train.shots if self.train is not None else 0
        j = self.train.count if self.train is not None else 0
        _check_total(
            train=b["train"], terminal=b["terminal"], live=b["live"], cap=self.image_cap, shots=k,
            blocks=j, slots=self.slots, selector=self.selector.name,
            unbounded=self.selector.max_shown(self.slots) is None, budgeted=isinstance(self.selector, ImageBudgeted),
        )
        return b["total"]

    # ---- per request ---------------------------------------------------------------------------

    def _observation_message(self, obs: Observation) -> UserMessage:
        return self._observations.get(obs, lambda: live_observation_message(
            obs.step, obs.state, self.spec, self.image_cache.encode_observation(obs, self.spec)))

    def _live_messages(self, interactions: Sequence[Interaction], current: Observation, shown: set[int],
                       stable: set[int]) -> tuple[list[Message], int]:
        """LIVE memory in order: shown interactions in full, merged gaps for the rest, the current view.

        An observation equal to the one just shown (adjacent chunks) is not repeated. A stable chunk's
        end observation carries a cache mark while every chunk shown before it is stable too.
        """
        live: list[Message] = []
        pending: list[dict[str, Any]] = []
        last_shown: int | None = None
        prefix_stable = True  # every shown chunk so far is stable, so a mark here stays valid
        gaps = 0

        def flush() -> None:
            nonlocal gaps
            if pending:
                live.append(gap_message(live_gap(pending, self.gap_chunks)))
                pending.clear()
                gaps += 1

        def show(obs: Observation) -> None:
            nonlocal last_shown
            if last_shown != obs.step:
                live.append(self._observation_message(obs))
                last_shown = obs.step

        prev_end = 0
        for j, it in enumerate(interactions):
            if prev_end < it.start_step:
                pending.append(unrecorded_entry(prev_end, it.start_step))
            if j in shown:
                flush()
                show(it.start_observation)
                for ex in it.exchanges:
                    live.extend(self._exchanges.get(ex, partial(exchange_messages, ex)))
                # Interaction keeps exchanges and notices apart (no interleaving order), so notices
                # (no-call, safety hold) follow the exchanges, just before the end observation.
                for text in it.notices:
                    live.append(notice_message(text))
                show(it.end_observation)
                if j in stable and prefix_stable:
                    end = live[-1]
                    assert isinstance(end, UserMessage)
                    live[-1] = self._marked.get(end, end.with_mark)
                else:
                    prefix_stable = False
            else:
                pending.append(omitted_chunk_entry(it))
            prev_end = it.end_step
        if prev_end < current.step:
            pending.append(unrecorded_entry(prev_end, current.step))
        flush()
        show(current)
        return live, gaps

    def build(
        self,
        interactions: Sequence[Interaction],
        current: Observation,
        tail: Sequence[Exchange | Notice | str] = (),
    ) -> Request:
        """The request at ``current``: fixed prefix, LIVE memory, current observation, tail."""
        check_committed(interactions)
        if interactions and current.step < interactions[-1].end_step:
            raise ValueError(
                f"current observation at step {current.step} is older than the last committed "
                f"interaction's end {interactions[-1].end_step}"
            )
        selection = self.selector.select(interactions, current.step, self.max_steps, self.slots)
        shown = set(selection.shown)
        stable = set(selection.stable)
        if any(not 0 <= j < len(interactions) for j in shown) or not stable <= shown:
            raise ValueError(
                f"memory selector {self.selector.name!r} returned shown={selection.shown} "
                f"stable={selection.stable} for {len(interactions)} interactions; stable must be a "
                f"subset of shown and every index in range."
            )

        live, gaps = self._live_messages(interactions, current, shown, stable)
        for item in tail:
            if isinstance(item, Exchange):
                live.extend(self._exchanges.get(item, partial(exchange_messages, item)))
            elif isinstance(item, (str, Notice)):
                live.append(notice_message(item))
            else:
                raise TypeError(f"request tail items are Exchange, a notice (to_json) or str, got {type(item).__name__}")

        messages = (*self.prefix, *live)
        live_images = sum(1 for m in live if isinstance(m, UserMessage) for p in m.parts if isinstance(p, ImagePart))
        count = self.prefix_images + live_images
        if count > self.image_cap:
            raise ImageBudgetError(
                f"the request at step {current.step} holds {count} images (TRAIN {self.prefix_images} + "
                f"LIVE {live_images}) but image_cap is {self.image_cap}; selector {self.selector.name!r} "
                f"showed {len(shown)} interactions. Lower memory_slots (B) or blocks_per_demo (J), or use "
                f"a bounded selector (memory=anchored); nothing is trimmed to fit."
            )
        return Request(
            instructions=self.instructions,
            tool=self.tool,
            messages=messages,
            stable_prefix_hash=self.stable_prefix_hash,
            image_count=count,
            step=current.step,
            horizon=self.horizon,
            prefix_length=len(self.prefix),
            meta={
                "selector": self.selector.name,
                "interactions": len(interactions),
                "shown": sorted(shown),
                "stable": sorted(stable),
                "gaps": gaps,
                "tail": len(tail),
            },
        )


__all__ = [
    "ImageBudgetError", "check_image_budget", "check_memory_budget", "PrefixReport", "Request", "RequestBuilder",
    "prefix_is_stable",
    "image_tokens", "message_bytes", "message_json", "message_tokens",
]
