"""Provider-neutral requests: instructions, the one ``act`` tool, ordered messages, cache marks.

Order of every request (REFERENCE_SPEC §2.2):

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
import os
import tempfile
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .contracts import MemorySelector
from .demos import TrainBlock, TrainBundle, TrainObservation
from .grammar import (
    ACT,
    END_OF_REFERENCE,
    MAX_NOTE_CHARS,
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
    row_layout,
    task_text,
    unrecorded_entry,
)
from .images import ImageCache, camera_offsets, mosaic_size
from .memory import check_committed, fit_to_images, live_image_bound
from .types import CameraCalibration, EmbodimentSpec, Exchange, Interaction, Observation, TaskSpec


class ImageBudgetError(ValueError):
    """A configuration or request that needs more images than the per-request cap."""


# --------------------------------------------------------------------------------------------------
# Instructions and the act tool
# --------------------------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return f"{x:g}"


def instructions_text(
    spec: EmbodimentSpec,
    task: TaskSpec,
    horizon: int,
    *,
    step_limit: int,
    train: bool,
    calibration: CameraCalibration | None,
    plan_rows: int | None = None,
) -> str:
    """The system instructions, generated from the embodiment and task (REFERENCE_SPEC §2.6 adapted).

    The task's own text (instruction, description, rubric) is the first user message of the fixed
    prefix, as in the reference; here the task contributes its bound overrides and name. With
    ``plan_rows`` above ``horizon`` the model predicts a longer plan of which ``horizon`` rows run
    per segment (action reuse); ``None`` or ``horizon`` keeps the one-segment text unchanged.
    """
    spec = spec.with_bounds(task.max_translation_m, task.max_rotation_rad)
    arms = spec.arms
    multi = len(arms) > 1
    d_a = spec.action_dim
    frames = ", ".join(f"`{a.name}`: `{a.controlled_frame}`" for a in arms)
    state_keys = "; ".join(
        f"`{a.name}`: `{a.state_prefix}arm_joint_state` ({a.dof} joint angles, rad), "
        f"`{a.state_prefix}ee_joint_state` (gripper), `{a.state_prefix}ee_pose` ([x, y, z, qw, qx, qy, qz])"
        for a in arms
    )
    grip_keys = ", ".join(f"`{a.state_prefix}ee_joint_state`" for a in arms)
    rules = [
        f"You control the {spec.name} robot ({'arms ' + ', '.join(spec.arm_names) if multi else 'one arm'}). "
        f"{spec.description} Each turn you receive RGB images, the task instruction and proprioception, and "
        f"you answer with exactly one `{ACT}` tool call. Reason internally; `execution_note` is a brief note "
        f"of intent and uncertainty (at most {MAX_NOTE_CHARS} characters). You have no access to object "
        f"poses, rewards, task code or scene layouts. The task ({task.name}) is described in the first "
        "user message.",
        f"The end effector (EE) of {'each arm' if multi else 'the arm'} is its controlled frame ({frames}): "
        "the point whose pose ee_pose reports and whose pose the increments move (the robot description "
        f"above says where it sits). Positions are in the {spec.frame_description}; "
        f"quaternions are [w, x, y, z].",
        ("Use each arm in its own part of the workspace and never cross the arms. " if multi else "")
        + "Keep configuration continuity and a margin from full extension.",
        "Gripper values are normalised opening targets: 0 fully closed, 1 fully open; keep 0 while holding "
        f"an object. This is position control, not force control. The reported gripper state ({grip_keys}) "
        "is the previous command, not the measured aperture, so judge whether an object is held from the images.",
        f"Each action row has {d_a} numbers: {row_layout(spec)}, at most six decimals. "
        f"robot_state keys per arm: {state_keys}.",
        "Action space: per arm, [dx, dy, dz] is a world-frame translation increment in metres and "
        "[rx, ry, rz] a world-frame rotation-vector increment in radians (axis times angle, not Euler "
        "angles). Start from the latest observed EE pose and accumulate within a chunk: "
        "p_next = p_prev + d, q_next = exp(rotvec) ⊗ q_prev (the increment multiplies on the left). "
        "The gripper number is an absolute target, not an increment.",
        f"Bounds per step and per arm: translation norm ≤ {_fmt(spec.max_translation_m)} m and "
        f"rotation-vector norm ≤ {_fmt(spec.max_rotation_rad)} rad (Euclidean norms, not per-axis "
        "limits). A call with any row outside the bounds executes nothing and returns an invalid-action receipt.",
        *_workspace_rule(spec),
        _rows_rule(horizon, plan_rows)
        + f"Commands run at {_fmt(spec.control_hz)} Hz, one row per control step. The episode ends after "
        f"{step_limit} steps or when the environment ends it; keep acting until then.",
        "Receipts report the predicted, dispatched and executed step counts, the executed step interval "
        "and any discarded suffix; a rejected act executes zero steps. After a tracking interruption, "
        "replan from the latest observation. Small tracking residuals do not prove a grasp or task "
        "completion. The observation after a receipt shows the state after the executed prefix.",
    ]
    if train:
        rules.append(
            "TRAIN examples are separate recorded trajectories of this task in other layouts. Learn the "
            "progression and the action scale from them; do not replay their coordinates or assume their "
            "layout matches yours. TRAIN receipts are synthetic: rebuilt from the recorded rows and the "
            "recorded result state, not controller feedback. A plan is not evidence of an outcome."
        )
    rules.append(
        "TRAIN examples and retained LIVE chunks each show a start observation, the act call, its receipt "
        "and the immediate result observation. <TRAJECTORY_GAP> marks omitted history: observations on "
        "either side of it are not consecutive. Gap summaries describe execution and stated intent, not "
        "success; execution_note is kept verbatim when a chunk is summarised. "
        '<OBSERVATION_END step="N"/> closes one observation\'s views and never means the episode ended. '
        "Use the latest LIVE observation for current geometry."
    )
    rules.append(_continuity_rule(spec))
    rules.append(_images_rule(spec))
    rules.extend(_calibration_rule(spec, calibration, train))
    return "\n\n".join(rules)


def _continuity_rule(spec: EmbodimentSpec) -> str:
    """The joint-continuity guard and what its refusals say."""
    return (
        "Before each LIVE step the controller solves inverse kinematics and rejects a solution whose joint "
        f"change exceeds {_fmt(spec.max_joint_step_rad)} rad relative to the observed joints or to the "
        "previous accepted target. A rejected step moves no arm and no gripper, and the rest of the chunk "
        "is discarded; replan with smaller increments. The receipt's largest_admissible_scale is the "
        "factor by which the refused row would have passed (0: even holding still jumps, so replan from "
        "the latest observation). A target the arm cannot reach is refused with its "
        "nearest_reachable_position_m. After repeated refusals the controller holds the arm for one step "
        "and says why."
    )


def _images_rule(spec: EmbodimentSpec) -> str:
    """What one observation image is: one camera, or the cameras' tiles left to right."""
    width, height = mosaic_size(spec)
    offsets = camera_offsets(spec)
    if len(spec.cameras) == 1:
        cam = spec.cameras[0]
        return (f"Each observation is one {cam.width}×{cam.height} image from camera `{cam.name}`"
                + (f" ({cam.role})." if cam.role else "."))
    tiles = ", ".join(
        f"`{c.name}`{' (' + c.role + ')' if c.role else ''} {c.width}×{c.height} at "
        f"x {offsets[c.name]}–{offsets[c.name] + c.width}"
        for c in spec.cameras
    )
    return (
        f"Each observation is one native {width}×{height} image joining {len(spec.cameras)} cameras "
        f"left to right with no labels: {tiles}."
    )


def _calibration_rule(spec: EmbodimentSpec, calibration: CameraCalibration | None, train: bool) -> list[str]:
    """How to project with the head-camera calibration (only when one is sent)."""
    head = spec.head_camera
    if not head or (calibration is None and not train):
        return []
    off = camera_offsets(spec).get(head, 0)
    cam = next((c for c in spec.cameras if c.name == head), None)
    size = f" ({cam.width}×{cam.height})" if cam else ""
    return [
        f"The head-camera calibration (`{head}`) is fixed per episode, with separate TRAIN and "
        f"TEST_RUNTIME matrices. K applies to the `{head}` tile{size} before the mosaic offset. "
        "camera_to_environment T maps camera axes (+X right, +Y up, −Z forward) into the world frame "
        "(the frame of ee_pose). "
        "Projection of a point p: u = inverse(T)·[p, 1]; v = [u.x, −u.y, −u.z]; h = K·v; "
        f"uv_tile = h.xy / h.z for v.z > 0; uv_mosaic = uv_tile + [{off}, 0]. Pixels use continuous "
        f"top-left coordinates with no pixel-centre correction. This covers `{head}` only."
    ]


def _workspace_rule(spec: EmbodimentSpec) -> list[str]:
    """The workspace box sentence (nothing when the embodiment has no box): the executor's own numbers."""
    lo, hi = spec.workspace_low, spec.workspace_high
    if lo is None and hi is None:
        return []
    lo = (None,) * 3 if lo is None else lo
    hi = (None,) * 3 if hi is None else hi
    ranges = ", ".join(
        f"{axis} {'−∞' if a is None else _fmt(a)}..{'∞' if b is None else _fmt(b)}"
        for axis, a, b in zip("xyz", lo, hi)
    )
    who = "every arm's" if len(spec.arms) > 1 else "the"
    return [
        f"Workspace box for {who} EE target (world frame, metres): {ranges}. A row whose accumulated "
        "target leaves the box is refused with the nearest admissible position; the rows before it run."
    ]


def _rows_rule(horizon: int, plan_rows: int | None) -> str:
    if plan_rows is None or plan_rows == horizon:
        return f"Predict exactly {horizon} rows per act call; at most {horizon} execute. "
    return (
        f"Predict exactly {plan_rows} rows per act call: a plan executed in segments of {horizon} rows. "
        f"After each segment a gate may run the next {horizon} rows of the same plan without a new call "
        "(the receipt then reports reused_steps and gate_votes); otherwise the unexecuted rows are "
        "discarded and you plan again from the latest observation. "
    )


def act_tool(spec: EmbodimentSpec, horizon: int, plan_rows: int | None = None) -> dict[str, Any]:
    """The one strict tool: exactly P rows of d_a numbers and a note of at most 400 characters.

    P is ``plan_rows`` when given (a longer plan executed in ``horizon``-row segments), else H.
    """
    d_a = spec.action_dim
    rows = horizon if plan_rows is None else int(plan_rows)
    return {
        "name": ACT,
        "description": (
            f"Submit the predicted action tensor [{rows},{d_a}]. Receive the actually executed "
            "range and the current RGB views."
        ),
        "strict": True,
        "parameters": {
            "type": "object",
            "additionalProperties": False,
            "properties": {
                "actions": {
                    "type": "array",
                    "minItems": rows,
                    "maxItems": rows,
                    "items": {
                        "type": "array",
                        "minItems": d_a,
                        "maxItems": d_a,
                        "items": {"type": "number"},
                    },
                },
                "execution_note": {"type": "string", "maxLength": MAX_NOTE_CHARS},
            },
            "required": ["actions", "execution_note"],
        },
    }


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
    """One provider-neutral model request (``providers`` turns it into a wire payload)."""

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

    def to_json(self, blob_dir: str | os.PathLike | None = None) -> dict[str, Any]:
        """The request as JSON with images as ``{"sha256", "bytes"}``; blobs written once to ``blob_dir``."""
        if blob_dir is not None:
            write_blobs(self.images(), blob_dir)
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


def write_blobs(images: Sequence[ImagePart], blob_dir: str | os.PathLike) -> int:
    """Write each image as ``<sha256>.jpg`` unless present (atomic rename); returns files written."""
    root = Path(blob_dir)
    root.mkdir(parents=True, exist_ok=True)
    written = 0
    seen: set[str] = set()
    for img in images:
        if img.sha256 in seen:
            continue
        seen.add(img.sha256)
        path = root / f"{img.sha256}.jpg"
        if path.exists():
            continue
        fd, tmp = tempfile.mkstemp(dir=root, prefix=f".{img.sha256[:12]}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(img.jpeg)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        written += 1
    return written


# --------------------------------------------------------------------------------------------------
# Image budget
# --------------------------------------------------------------------------------------------------


def _check_total(
    *, train: int, terminal: int, live: int, cap: int, shots: int, blocks: int, slots: int,
    selector: str, unbounded: bool,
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
    fix = "Lower blocks_per_demo (J) or memory_slots (B)"
    if unbounded:
        fix += ", or use memory=anchored"
    raise ImageBudgetError(
        f"requests may need {total} images but image_cap is {cap}: TRAIN {train} (K={shots} "
        f"demonstrations x J={blocks} windows x 2 endpoints{extra}, shared endpoints once) + LIVE "
        f"{live_how}. {fix}; nothing is trimmed to fit."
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
) -> int:
    """Config-time check of ``2·K·J + terminal + 2·B <= cap`` (before any bundle or simulator exists).

    ``max_shown`` is the selector's bound on interactions shown in full (``None``: unbounded,
    then only the TRAIN part and the current view are checked here; ``RequestBuilder`` checks
    the exact count per episode and per request). ``live_images``, when given, is the selector's
    own worst case (``memory.live_image_bound``: adjacent chunks share an endpoint image) and
    replaces ``2·max_shown``. Returns the worst-case image count.
    """
    train = train_images(shots, blocks_per_demo, terminal_observations)
    live = live_images if live_images is not None else (1 if max_shown is None else max(1, 2 * max_shown))
    _check_total(
        train=train, terminal=terminal_observations if shots else 0, live=live, cap=image_cap,
        shots=shots, blocks=blocks_per_demo, slots=slots, selector=selector or "configured",
        unbounded=unbounded,
    )
    return train + live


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
        if plan_rows is not None and plan_rows < horizon:
            raise ValueError(
                f"plan_rows={plan_rows} is below the executed segment length H={horizon}; set "
                f"plan_rows >= {horizon} or plan_rows=null."
            )
        if max_steps < 1:
            raise ValueError(f"step limit T={max_steps} is not valid; it must be >= 1.")
        self.spec = spec.with_bounds(task.max_translation_m, task.max_rotation_rad)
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
        self.instructions = instructions_text(
            self.spec, task, self.horizon, step_limit=self.max_steps,
            train=train is not None and train.shots > 0, calibration=runtime_calibration,
            plan_rows=plan_rows,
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
        self._obs_memo: dict[int, tuple[weakref.ref, UserMessage]] = {}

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
            unbounded=self.selector.max_shown(self.slots) is None,
        )
        return b["total"]

    # ---- per request ---------------------------------------------------------------------------

    def _observation_message(self, obs: Observation) -> UserMessage:
        oid = id(obs)
        memo = self._obs_memo.get(oid)
        if memo is not None and memo[0]() is obs:
            return memo[1]
        image = self.image_cache.encode_observation(obs, self.spec)
        msg = live_observation_message(obs.step, obs.state, self.spec, image)
        ref = weakref.ref(obs, lambda r, oid=oid: self._forget(oid, r))
        self._obs_memo[oid] = (ref, msg)
        return msg

    def _forget(self, oid: int, ref: weakref.ref) -> None:
        memo = self._obs_memo.get(oid)
        if memo is not None and memo[0] is ref:
            del self._obs_memo[oid]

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
                live.append(gap_message(live_gap(pending)))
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
                    live.extend(exchange_messages(ex))
                # Interaction keeps exchanges and notices apart (no interleaving order), so notices
                # (no-call, safety hold) follow the exchanges, just before the end observation.
                for text in it.notices:
                    live.append(notice_message(text))
                show(it.end_observation)
                if j in stable and prefix_stable:
                    end = live[-1]
                    assert isinstance(end, UserMessage)
                    live[-1] = end.with_mark()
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
        tail: Sequence[Exchange | str] = (),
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
                live.extend(exchange_messages(item))
            elif isinstance(item, str):
                live.append(notice_message(item))
            else:
                raise TypeError(f"request tail items are Exchange or str, got {type(item).__name__}")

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
    "ImageBudgetError",
    "check_image_budget",
    "ImagePart",
    "Message",
    "Request",
    "RequestBuilder",
    "TextPart",
    "ToolCall",
    "ToolResult",
    "UserMessage",
    "act_tool",
    "image_tokens",
    "instructions_text",
    "message_bytes",
    "message_json",
    "message_tokens",
    "write_blobs",
]
