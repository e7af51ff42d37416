"""The interaction grammar: records → provider-neutral content parts and messages.

Every demonstration (TRAIN) or rollout (LIVE) interaction is read by the model as
``observation → act call → receipt → result observation``; omitted history is an explicit
``<TRAJECTORY_GAP>`` record. This module turns each record into text/image parts with the exact
serialisation of the reference harness (state JSON and receipts with Python's default separators,
gaps, calibration and act arguments compact). It decides nothing about which records are shown:
that is ``memory`` (LIVE) and ``demos`` (TRAIN); ordering and cache marks are ``requests``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import orientation_error, vector_norm
from .images import EncodedImage
from .types import (
    ARM_ACTION_COLUMNS,
    ArmCommand,
    CameraCalibration,
    ControllerEvent,
    EmbodimentSpec,
    Exchange,
    ExecutionReceipt,
    FloatArray,
    Interaction,
    Notice,
    RobotState,
    TaskSpec,
    TrajectoryGap,
)

# --------------------------------------------------------------------------------------------------
# Provider-neutral content
# --------------------------------------------------------------------------------------------------

#: Decimals of every number a model reads (the action rows allow at most six).
NDIGITS = 6
#: Longest ``execution_note`` of an act call: the tool schema, the instructions and validation all say this.
MAX_NOTE_CHARS = 400


@dataclass(frozen=True)
class TextPart:
    text: str
    cache_mark: bool = False
    """A cache-boundary hint: everything up to and including this part is a stable prefix."""


@dataclass(frozen=True)
class ImagePart:
    jpeg: bytes = field(repr=False)
    sha256: str
    detail: str = "original"
    width: int = 0
    height: int = 0

    @classmethod
    def of(cls, image: EncodedImage, detail: str = "original") -> ImagePart:
        return cls(image.jpeg, image.sha256, detail, image.width, image.height)


Part = TextPart | ImagePart


@dataclass(frozen=True)
class UserMessage:
    parts: tuple[Part, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.parts, tuple):
            object.__setattr__(self, "parts", tuple(self.parts))

    @property
    def marked(self) -> bool:
        return any(isinstance(p, TextPart) and p.cache_mark for p in self.parts)

    def with_mark(self) -> UserMessage:
        """This message with a cache mark on its last part (which must be text)."""
        last = self.parts[-1]
        if not isinstance(last, TextPart):
            raise ValueError("cache marks go on text delimiters; this message ends with an image")
        return UserMessage((*self.parts[:-1], TextPart(last.text, cache_mark=True)))


@dataclass(frozen=True)
class ToolCall:
    """The model's (or a TRAIN block's) ``act`` call, arguments kept verbatim."""

    call_id: str
    name: str
    arguments: str
    reasoning: tuple[Any, ...] = ()
    """Opaque provider reasoning items replayed unchanged before the call."""


@dataclass(frozen=True)
class ToolResult:
    call_id: str
    output: str


Message = UserMessage | ToolCall | ToolResult

# --------------------------------------------------------------------------------------------------
# Fixed texts
# --------------------------------------------------------------------------------------------------

END_OF_REFERENCE = (
    "END OF FIXED TASK REFERENCE. Subsequent observations belong to the active episode."
)

#: What a local safety hold commands (``Executor.safety_hold``; its event, the hold's receipt and the instructions say so).
HOLD_ARM_TARGETS = ("the joint targets of the last executed step, repeated (the observed joints when no step has "
                    "run since the observation)")
HOLD_GRIPPER_TARGETS = "copied from the latest observed commanded state"
#: What a hold does to the arm, in the instructions' words (tests/test_request_text.py measures it).
HOLD_EFFECT = ("An arm at rest stays where it is; an arm still moving comes to rest at its last target, "
               "drifting by less than one step's translation bound")

CAMERA_AXES = "+X right, +Y up, -Z forward (OpenGL camera axes)"
"""The camera-axes convention ``camera_to_environment`` maps from, stated in the block itself."""


def _compact(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False)


def _numpy_to_json(value: Any) -> Any:
    # Receipts built from numpy arithmetic may hold numpy scalars or arrays; anything else is a bug.
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _spaced(obj: Any) -> str:
    return json.dumps(obj, ensure_ascii=False, default=_numpy_to_json)


def plain_number(value: float, ndigits: int = NDIGITS) -> float:
    """``value`` rounded to ``ndigits`` decimals, a negative zero made positive.

    Rounding a tiny negative number gives ``-0.0``, which JSON prints as ``-0.0``: a sign the
    model would read as a direction where there is none (``+ 0.0`` turns ``-0.0`` into ``0.0`` and
    leaves every other float as it is).
    """
    return round(float(value), ndigits) + 0.0


def plain_state(robot_state: Mapping[str, Any]) -> dict[str, Any]:
    """A ``robot_state`` object with its numbers' negative zeros made positive (already rounded)."""
    return {k: [v + 0.0 if isinstance(v, float) else v for v in values] if isinstance(values, list) else values
            for k, values in robot_state.items()}


def row_layout(spec: EmbodimentSpec) -> str:
    """How one action row is laid out, in the words both the instructions and validation errors use."""
    cols = ", ".join(ARM_ACTION_COLUMNS)
    if len(spec.arms) == 1:
        return f"[{cols}]"
    return "[" + " | ".join(f"{a.name}: {cols}" for a in spec.arms) + "]"


def task_text(task: TaskSpec) -> str:
    """The TASK record: instruction, official description, optional comment, scoring rubric."""
    parts = [f"TASK:\n{task.instruction}"]
    if task.description:
        parts.append(f"OFFICIAL DESCRIPTION:\n{task.description}")
    if task.comment:
        parts.append(f"OFFICIAL COMMENT:\n{task.comment}")
    rubric = task.rubric
    if rubric:
        parts.append(f"OFFICIAL SCORING:\n{rubric}")
    return "\n\n".join(parts)


def observation_end(step: int) -> str:
    return f'<OBSERVATION_END step="{int(step)}"/>'


def _matrix(m: FloatArray, ndigits: int) -> list[list[float]]:
    return [[_num(v, ndigits) for v in row] for row in np.asarray(m, dtype=float)]


def _num(v: float, ndigits: int) -> float | int:
    r = round(float(v), ndigits)
    # 0, 1 and 320 read better (and shorter) as integers, as the reference prints them.
    return int(r) if r.is_integer() else r


def calibration_json(
    calibration: CameraCalibration,
    source: str,
    *,
    reference_step: int = 0,
    applies_to: str | None = None,
    applies_to_call_id_prefix: str | None = None,
    ndigits: int = 6,
) -> dict[str, Any]:
    """The head-camera calibration block (``source`` is ``TRAIN`` or ``TEST_RUNTIME``)."""
    out: dict[str, Any] = {
        "head_camera_calibration": {
            "source": source,
            "camera": calibration.camera,
            "reference_step": int(reference_step),
            "image_size": [int(calibration.width), int(calibration.height)],
            "intrinsic_matrix": _matrix(calibration.intrinsics, ndigits),
            "camera_to_environment": _matrix(calibration.camera_to_world, ndigits),
            "camera_axes": CAMERA_AXES,
        }
    }
    if applies_to is not None:
        out["applies_to"] = applies_to
    if applies_to_call_id_prefix is not None:
        out["applies_to_call_id_prefix"] = applies_to_call_id_prefix
    return out


def calibration_text(calibration: CameraCalibration, source: str, **kwargs: Any) -> str:
    return _compact(calibration_json(calibration, source, **kwargs))


# --------------------------------------------------------------------------------------------------
# Observations
# --------------------------------------------------------------------------------------------------


def observation_state_text(
    step: int,
    robot_state: Mapping[str, Any],
    *,
    source: str | None = None,
    end_of_example: bool = False,
) -> str:
    """The state JSON of an observation; TRAIN adds a leading ``source`` key."""
    out: dict[str, Any] = {}
    if source is not None:
        out["source"] = source
    out["observation_step"] = int(step)
    out["robot_state"] = plain_state(robot_state)
    if end_of_example:
        out["end_of_example"] = True
    return _spaced(out)


def observation_parts(
    step: int,
    robot_state: Mapping[str, Any],
    image: EncodedImage,
    *,
    source: str | None = None,
    end_of_example: bool = False,
    detail: str = "original",
) -> tuple[Part, ...]:
    """``[state JSON, one mosaic image, <OBSERVATION_END step="N"/>]``."""
    return (
        TextPart(observation_state_text(step, robot_state, source=source, end_of_example=end_of_example)),
        ImagePart.of(image, detail),
        TextPart(observation_end(step)),
    )


def live_observation_message(
    step: int, state: RobotState, spec: EmbodimentSpec, image: EncodedImage
) -> UserMessage:
    return UserMessage(observation_parts(step, state.to_json(spec), image))


# --------------------------------------------------------------------------------------------------
# Gaps
# --------------------------------------------------------------------------------------------------


def gap_text(gap: TrajectoryGap) -> str:
    return f"<TRAJECTORY_GAP>{_compact(gap.to_json())}</TRAJECTORY_GAP>"


def gap_message(gap: TrajectoryGap) -> UserMessage:
    return UserMessage((TextPart(gap_text(gap)),))


def omitted_chunk_entry(interaction: Interaction) -> dict[str, Any]:
    """Summary of an omitted LIVE chunk: its interval and execution metadata, note verbatim."""
    return {
        "action_interval": [interaction.start_step, interaction.end_step],
        "execution": interaction.summary(),
    }


def unrecorded_entry(start: int, end: int) -> dict[str, Any]:
    return {"action_interval": [int(start), int(end)], "reason": "unrecorded_interval"}


def live_gap(entries: Sequence[Mapping[str, Any]], chunks_listed: int | None = None) -> TrajectoryGap:
    """One merged LIVE gap over consecutive omitted entries: ``[first.start, last.end)``.

    ``chunks_listed``: how many of the latest entries its summary lists one by one (``None``: all,
    the reference format; the memory selector's ``gap_chunks`` option).
    """
    if not entries:
        raise ValueError("a LIVE gap needs at least one omitted entry")
    return TrajectoryGap(
        source="LIVE",
        reason="compressed_history",
        start=int(entries[0]["action_interval"][0]),
        end=int(entries[-1]["action_interval"][1]),
        chunks=tuple(entries),
        chunks_listed=chunks_listed,
    )


# --------------------------------------------------------------------------------------------------
# Act calls, receipts, notices
# --------------------------------------------------------------------------------------------------

ACT = "act"


def act_arguments(rows: Iterable[Iterable[float]], note: str = "") -> str:
    """Compact JSON arguments of an ``act`` call (a negative zero written as ``0.0``)."""
    return _compact({"actions": [[float(v) + 0.0 for v in row] for row in rows], "execution_note": note})


def receipt_text(receipt: Mapping[str, Any]) -> str:
    """A receipt as the tool-result string (default separators)."""
    return _spaced(dict(receipt))


def exchange_messages(exchange: Exchange) -> tuple[ToolCall, ToolResult]:
    call = exchange.call
    return (
        ToolCall(call.call_id, ACT, call.arguments, tuple(call.reasoning)),
        ToolResult(call.call_id, receipt_text(exchange.receipt)),
    )


def notice_text(notice: Notice | str) -> str:
    """A notice as the user text the model reads: a receipt's JSON (default separators, non-ASCII kept
    as it is, like every other record), a text as it is."""
    return notice if isinstance(notice, str) else _spaced(notice.to_json())


def notice_message(notice: Notice | str) -> UserMessage:
    return UserMessage((TextPart(notice_text(notice)),))


def command_json(spec: EmbodimentSpec, commands: Mapping[str, ArmCommand]) -> dict[str, list[float]]:
    """An absolute command dict as receipts and ledgers show it: float32 values rounded to
    ``NDIGITS`` decimals (the action rows' precision), arm order.

    Keys are ``{prefix}ee_pose`` (7) and ``{prefix}ee_joint_state`` (1) per arm. LIVE receipts
    (execution) and synthetic TRAIN receipts (demos) must both build commands through this
    function (``execution_receipt`` does), or their ledger hashes are not comparable.
    """
    out: dict[str, list[float]] = {}
    for arm in spec.arms:
        cmd = commands[arm.name]
        out[f"{arm.state_prefix}ee_pose"] = [round(v, NDIGITS) + 0.0 for v in np.asarray(cmd.pose, np.float32).tolist()]
        out[f"{arm.state_prefix}ee_joint_state"] = [plain_number(float(np.float32(cmd.gripper)))]
    return out


def ledger_sha256(entries: Sequence[Mapping[str, Any]]) -> str:
    """SHA-256 of ``json.dumps([{"step": k, "command": cmd}, ...], sort_keys=True)`` (the reference harness's ledger hash)."""
    return hashlib.sha256(json.dumps(list(entries), sort_keys=True).encode("utf-8")).hexdigest()


def execution_receipt(
    spec: EmbodimentSpec, start: int, executed: Sequence[tuple[int, Mapping[str, ArmCommand]]], *, predicted_steps: int,
    dispatched_steps: int, latest_tracking: dict[str, Any], controller_events: list[ControllerEvent] | None,
    sampled_steps: list[int], **optional: Any,
) -> ExecutionReceipt:
    """The receipt of the commands ``executed`` from step ``start``, each ``(step reached, absolute commands)``.

    The one place a receipt's command ledger is built: the executed interval and count, the ledger hash and the
    last submitted command all come from ``executed``, so the executor's, the plan-reuse merge's and the synthetic
    TRAIN receipts (demos) hash alike. ``optional``: the rest of ``ExecutionReceipt``'s fields (``terminal``, ``source``,
    ``result_state``, ``reused_steps``, ``gate_votes``).
    """
    ledger: list[dict[str, Any]] = [{"step": step, "command": command_json(spec, commands)} for step, commands in executed]
    return ExecutionReceipt(
        start_step=start, end_step=start + len(ledger), predicted_steps=predicted_steps, dispatched_steps=dispatched_steps,
        executed_steps=len(ledger), ledger_sha256=ledger_sha256(ledger),
        last_submitted_command=ledger[-1]["command"] if ledger else {}, latest_tracking=latest_tracking,
        controller_events=controller_events, sampled_steps=sampled_steps, **optional,
    )


def tracking_json(
    spec: EmbodimentSpec, commands: Mapping[str, ArmCommand], state: RobotState
) -> dict[str, dict[str, float]]:
    """Per-arm residual of an absolute command against an observed state (grippers excluded).

    Rounded to ``NDIGITS`` decimals like every number a model reads: a residual at the 1e-16 level
    differs between identical runs, and 17 digits cost tokens without telling the model anything.
    """
    out: dict[str, dict[str, float]] = {}
    for arm in spec.arms:
        cmd = commands[arm.name]
        obs = np.asarray(state.arms[arm.name].ee_pose, dtype=float)
        pose = np.asarray(cmd.pose, dtype=float)
        out[arm.name] = {
            "position_error_m": round(vector_norm(pose[:3] - obs[:3]), NDIGITS),
            "orientation_error_rad": round(orientation_error(pose[3:], obs[3:]), NDIGITS),
        }
    return out


__all__ = [
    "ACT",
    "MAX_NOTE_CHARS",
    "NDIGITS",
    "END_OF_REFERENCE",
    "HOLD_ARM_TARGETS",
    "HOLD_EFFECT",
    "HOLD_GRIPPER_TARGETS",
    "ImagePart",
    "Message",
    "Part",
    "TextPart",
    "ToolCall",
    "ToolResult",
    "UserMessage",
    "act_arguments",
    "calibration_json",
    "calibration_text",
    "command_json",
    "exchange_messages",
    "execution_receipt",
    "gap_message",
    "gap_text",
    "ledger_sha256",
    "live_gap",
    "live_observation_message",
    "notice_message",
    "notice_text",
    "observation_end",
    "observation_parts",
    "observation_state_text",
    "omitted_chunk_entry",
    "plain_number",
    "plain_state",
    "receipt_text",
    "task_text",
    "tracking_json",
    "unrecorded_entry",
]
