"""Plain data types shared by every layer of RoboICL.

Floor 1 of the core: no simulator, no provider, no I/O. Everything here is a dataclass (or a small
enum of strings) so that plugins can build, compare and serialise these values without importing
anything else from the core.

Conventions used throughout:

* positions in metres, world frame (the embodiment's environment origin, world-aligned axes);
* quaternions ``[w, x, y, z]``; an EE pose is ``[x, y, z, qw, qx, qy, qz]`` (7 numbers);
* rotation increments are world-frame rotation vectors (axis * angle, radians);
* gripper values are absolute normalised targets: ``1`` fully open, ``0`` fully closed;
* step indices count control steps from the start of the episode; an executed interval ``[s, e]``
  means the robot was observed at ``s`` and at ``e`` with ``e - s`` steps executed in between.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Protocol, TypeAlias, runtime_checkable

import numpy as np
from numpy.typing import NDArray

#: The columns of one arm's block in an action row, in order: a world-frame translation increment (m), a
#: world-frame rotation-vector increment (rad) and the absolute gripper target. Every name of a column
#: (instructions, refusals, spec.json, exports, the viewer) comes from here.
ARM_ACTION_COLUMNS: tuple[str, ...] = ("dx", "dy", "dz", "rx", "ry", "rz", "gripper")
#: Width of one arm's block in an action row.
ARM_ACTION_WIDTH = len(ARM_ACTION_COLUMNS)

TASK_CATEGORIES: tuple[str, ...] = ("Open", "Memory", "Precision", "Long-Horizon")
#: TRAIN window selection rules (``window_method=...``; see ``demos.select_windows``).
WINDOW_METHODS: tuple[str, ...] = ("uniform", "terminal_fallback", "gripper_events")

#: Annotation aliases: float arrays (poses, joints, action rows, matrices) and ``HxWx3`` uint8 RGB images.
FloatArray = NDArray[np.float64]
ImageArray = NDArray[np.uint8]
#: A value as JSON holds it, and a results row (one ``results.jsonl`` line: an episode's outcome, accounting and
#: the settings it ran with), which the episode and run observers receive.
JsonValue: TypeAlias = "str | int | float | bool | None | list[JsonValue] | dict[str, JsonValue]"
ResultRow: TypeAlias = "Mapping[str, JsonValue]"


# --------------------------------------------------------------------------------------------------
# Embodiment description
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmSpec:
    """One controlled arm: its name, joints, controlled frame and state-key prefix."""

    name: str
    """Short arm name used in receipts and guard events (``left``, ``right`` or ``arm``)."""
    joint_names: tuple[str, ...]
    """Names of the arm joints the IK moves, root to tip (grippers excluded)."""
    controlled_frame: str
    """The body or frame whose pose the EE increments move (e.g. ``gripper_link`` = link 6)."""
    state_prefix: str = ""
    """Prefix of this arm's proprioception keys (``left_`` gives ``left_ee_pose``)."""

    @property
    def dof(self) -> int:
        return len(self.joint_names)


@dataclass(frozen=True)
class CameraSpec:
    """One camera the model sees."""

    name: str
    width: int = 640
    height: int = 480
    role: str = ""
    """What the camera shows, in words the instructions can quote (``left wrist``, ``head``)."""


@dataclass(frozen=True)
class EmbodimentSpec:
    """Everything about a robot that the request builder and the executor need to know."""

    name: str
    description: str
    """One paragraph the model reads: what the robot is and how it is laid out."""
    arms: tuple[ArmSpec, ...]
    cameras: tuple[CameraSpec, ...]
    """Cameras in mosaic order, left to right."""
    control_hz: float = 25.0
    max_translation_m: float = 0.03
    """Per-step, per-arm bound on the norm of the translation increment."""
    max_rotation_rad: float = 0.15
    """Per-step, per-arm bound on the norm of the rotation-vector increment."""
    max_joint_step_rad: float = 0.15
    """Joint-continuity guard limit (against observed joints and the previous accepted target)."""
    head_camera: str | None = None
    """Camera whose calibration block the model receives (``None``: no calibration block)."""
    frame_description: str = "world frame: positions relative to the environment origin, world-aligned axes, metres"
    workspace_low: tuple[float, float, float] | None = None
    """Optional axis-aligned workspace box for EE targets (safety check), lower corner."""
    workspace_high: tuple[float, float, float] | None = None

    @property
    def action_dim(self) -> int:
        """d_a: the width of one action row."""
        return ARM_ACTION_WIDTH * len(self.arms)

    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.arms)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def workspace_box(self) -> tuple[FloatArray, FloatArray] | None:
        """The workspace box as ``(low, high)`` arrays (an unset corner is ∓inf), or ``None``."""
        if self.workspace_low is None and self.workspace_high is None:
            return None
        low = np.full(3, -np.inf) if self.workspace_low is None else np.asarray(self.workspace_low, float)
        high = np.full(3, np.inf) if self.workspace_high is None else np.asarray(self.workspace_high, float)
        return low, high

    def arm_slice(self, index: int) -> slice:
        """Columns of arm ``index`` in an action row."""
        return slice(ARM_ACTION_WIDTH * index, ARM_ACTION_WIDTH * (index + 1))

    def gripper_column(self, index: int) -> int:
        """Column of arm ``index``'s gripper target in an action row (the last of its block)."""
        return ARM_ACTION_WIDTH * (index + 1) - 1

    def action_columns(self) -> tuple[str, ...]:
        """Names of an action row's columns in order: ``dx ... gripper`` for one arm, ``<arm>.dx ...`` for several."""
        if len(self.arms) == 1:
            return ARM_ACTION_COLUMNS
        return tuple(f"{a.name}.{c}" for a in self.arms for c in ARM_ACTION_COLUMNS)

    def with_bounds(self, max_translation_m: float | None = None, max_rotation_rad: float | None = None) -> EmbodimentSpec:
        """A copy with per-task overrides of the per-step bounds."""
        return replace(self, max_translation_m=self.max_translation_m if max_translation_m is None else max_translation_m,
                       max_rotation_rad=self.max_rotation_rad if max_rotation_rad is None else max_rotation_rad)

    def for_task(self, task: TaskSpec) -> EmbodimentSpec:
        """This spec with ``task``'s bound overrides: the bounds its instructions state and its executor enforces."""
        return self.with_bounds(task.max_translation_m, task.max_rotation_rad)


# --------------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stage:
    """One scored stage of a task; stages are ordered and the score is the highest reached."""

    name: str
    score: float
    description: str = ""


@dataclass(frozen=True)
class TaskSpec:
    """The public, model-visible description of a task plus its scoring stages.

    The predicates that decide which stage is reached live with the embodiment (they need
    privileged simulator state); this record is what every layer may read.
    """

    name: str
    embodiment: str
    category: str
    instruction: str
    description: str
    """The public task description shown to the model (``OFFICIAL DESCRIPTION``)."""
    stages: tuple[Stage, ...]
    step_limit: int
    comment: str = ""
    max_translation_m: float | None = None
    """Per-task override of the per-step translation bound (``None``: the embodiment's)."""
    max_rotation_rad: float | None = None
    terminal_fallback: bool = False
    """Select demonstration windows with the terminal-fallback rule."""
    demo_layout_offset: int = 10_000
    """Demonstration layouts are ``demo_layout_offset + i``, disjoint from evaluation layouts ``i``."""

    @property
    def rubric(self) -> str:
        """Scoring rubric text: one ``- Score N: condition`` line per stage."""
        lines = [f"- Score {_fmt_score(s.score)}: {s.description or s.name}" for s in self.stages]
        return "\n".join(lines)

    def demo_layout(self, index: int) -> int:
        return self.demo_layout_offset + index


def _fmt_score(score: float) -> str:
    return str(int(score)) if float(score).is_integer() else f"{score:g}"


@dataclass(frozen=True)
class Progress:
    """Privileged task progress: never reaches the model."""

    score: float
    stages: tuple[str, ...]
    """Names of the stages reached so far, in task order."""
    success: bool


# --------------------------------------------------------------------------------------------------
# Robot state and observations
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmState:
    """Proprioception of one arm."""

    joints: FloatArray
    """Joint positions (radians), root to tip, the arm's ``joint_names`` order."""
    gripper: float
    """The previous normalised gripper command (not the measured aperture)."""
    ee_pose: FloatArray
    """Controlled-frame pose ``[x, y, z, qw, qx, qy, qz]``, world frame."""


@dataclass(frozen=True)
class RobotState:
    """Whitelisted proprioception of the whole robot, keyed by arm name."""

    arms: Mapping[str, ArmState]

    def to_json(self, spec: EmbodimentSpec, ndigits: int = 6) -> dict[str, list[float]]:
        """The ``robot_state`` object of an observation record, keys in arm then field order."""
        out: dict[str, list[float]] = {}
        for arm in spec.arms:
            st = self.arms[arm.name]
            p = arm.state_prefix
            out[f"{p}arm_joint_state"] = _round_list(st.joints, ndigits)
            out[f"{p}ee_joint_state"] = _round_list([st.gripper], ndigits)
            out[f"{p}ee_pose"] = _round_list(st.ee_pose, ndigits)
        return out


def _round_list(values: Any, ndigits: int) -> list[float]:
    return [round(float(v), ndigits) for v in np.asarray(values, dtype=float).ravel()]


@dataclass(frozen=True)
class Observation:
    """What the robot perceives at one decision point: state, step and (optionally) RGB images.

    ``images`` maps camera name to an ``HxWx3`` uint8 RGB array; it is empty when the
    observation was taken without rendering (between decision points).
    """

    step: int
    state: RobotState
    images: Mapping[str, ImageArray] = field(default_factory=dict)

    @property
    def has_images(self) -> bool:
        return bool(self.images)


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics and camera-to-world extrinsics of one camera.

    ``camera_to_world`` maps camera axes in the OpenGL convention (+X right, +Y up, -Z forward)
    into the world frame; ``intrinsics`` is the 3x3 K for the delivered image size.
    """

    camera: str
    intrinsics: FloatArray
    camera_to_world: FloatArray
    width: int
    height: int


# --------------------------------------------------------------------------------------------------
# Actions, IK and execution
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActCall:
    """One ``act`` tool call as the model sent it (arguments kept verbatim)."""

    call_id: str
    arguments: str
    """The raw JSON argument string."""
    reasoning: tuple[Any, ...] = ()
    """Opaque provider reasoning items replayed unchanged in later requests."""


@dataclass(frozen=True)
class ActionChunk:
    """A validated ``act`` call: ``H x d_a`` increments and the execution note."""

    rows: FloatArray
    note: str
    call_id: str = ""


@dataclass(frozen=True)
class ArmCommand:
    """The absolute target of one arm for one step."""

    pose: FloatArray
    """``[x, y, z, qw, qx, qy, qz]``, world frame, normalised quaternion."""
    gripper: float


@dataclass(frozen=True)
class IKResult:
    """Outcome of one inverse-kinematics solve for one arm."""

    q: FloatArray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int = 0
    reached_pose: FloatArray | None = None
    """The tip pose at ``q`` (``[x, y, z, qw, qx, qy, qz]``): the closest the solve got to the target."""


@dataclass(frozen=True)
class ControllerEvent:
    """One guard event of a LIVE receipt: a refused row, an interrupted chunk, a veto or a safety hold.

    A kind sets only its own fields (``None``: absent). ``to_json()`` is the object the model reads, the set fields in
    field order.
    """

    type: str
    """``action_rejected_ik_continuity``, ``_unreachable`` or ``_workspace``; ``chunk_interrupted_tracking_error``;
    ``action_vetoed``; ``local_safety_hold``."""
    executed: bool | None = None
    rejected_action_executed: bool | None = None
    action_index: int | None = None
    """The refused row: an index into the act call's rows (counted across the segments of a gate-reused plan)."""
    discarded_commands: int | None = None
    violations: tuple[dict[str, Any], ...] | None = None
    """Per arm, why the row was refused: ``arm``, ``error`` and its figures."""
    arm_targets: str | None = None
    gripper_targets: str | None = None
    reason: str | None = None

    def to_json(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: list(v) if k == "violations" else v for k, v in out.items() if v is not None}


@dataclass
class ExecutionReceipt:
    """The result of executing (a prefix of) one action chunk, in the grammar's field order.

    ``to_json()`` gives the LIVE receipt the model reads (the reference harness's receipt format); TRAIN receipts
    set ``source="TRAIN"`` and carry ``result_state``.
    """

    start_step: int
    end_step: int
    predicted_steps: int
    dispatched_steps: int
    executed_steps: int
    ledger_sha256: str
    last_submitted_command: dict[str, Any]
    latest_tracking: dict[str, Any]
    controller_events: list[ControllerEvent] | None
    sampled_steps: list[int]
    terminal: bool | None = False
    source: str = "LIVE"
    result_state: dict[str, Any] | None = None
    reused_steps: int = 0
    """Steps executed from an earlier plan without a new model call (action-reuse gate)."""
    gate_votes: list[dict[str, Any]] = field(default_factory=list)

    SUCCESS_TEXT = "not supplied to policy; infer progress from RGB only"

    @property
    def unexecuted_steps(self) -> int:
        return self.predicted_steps - self.executed_steps

    @property
    def executed_indices(self) -> list[int]:
        return [0, self.executed_steps - 1] if self.executed_steps > 0 else []

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"source": "TRAIN"} if self.source == "TRAIN" else {}
        out.update(executed_step_interval=[self.start_step, self.end_step], predicted_steps=self.predicted_steps,
                   dispatched_steps=self.dispatched_steps, executed_steps=self.executed_steps,
                   unexecuted_steps=self.unexecuted_steps, executed_prediction_indices_inclusive=self.executed_indices,
                   executed_command_ledger_sha256=self.ledger_sha256, last_submitted_command=self.last_submitted_command,
                   latest_tracking=self.latest_tracking)
        if self.source == "TRAIN":
            out.update(result_state=self.result_state, controller_events=None, sampled_steps=self.sampled_steps,
                       terminal=None, success=None)
            return out
        out["controller_events"] = [e.to_json() for e in self.controller_events or []]
        if self.reused_steps:
            out["reused_steps"] = self.reused_steps
            out["gate_votes"] = self.gate_votes
        out["sampled_steps"] = self.sampled_steps
        out["terminal"] = bool(self.terminal)
        out["success"] = self.SUCCESS_TEXT
        return out


@dataclass(frozen=True)
class InvalidActionReceipt:
    """Zero-step receipt for an ``act`` call that failed parsing or validation."""

    observation_step: int
    detail: str
    error: str = "invalid_action_tensor"
    recovery: str = ("No motion occurred. Correct the tensor from the SAME latest observation; "
                     "do not compensate for unexecuted motion.")

    executed_steps = 0

    def to_json(self) -> dict[str, Any]:
        return {"executed": False, "executed_steps": 0, "observation_step": self.observation_step, "error": self.error,
                "detail": self.detail[:500], "recovery": self.recovery}


# --------------------------------------------------------------------------------------------------
# Memory records
# --------------------------------------------------------------------------------------------------


@runtime_checkable
class Notice(Protocol):
    """A receipt the model reads as a user text, not a tool result (``receipts.NoCallReceipt``, ``SafetyHoldReceipt``)."""
    def to_json(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Exchange:
    """One model call and the receipt it produced (tool call + tool result)."""

    call: ActCall
    receipt: Mapping[str, Any]
    """The receipt JSON the model saw as the tool result."""


@dataclass(frozen=True)
class Interaction:
    """A committed LIVE interaction: start observation, exchanges, receipt and end observation.

    Only positive-length transitions (``end_step > start_step``) are committed; earlier zero-step
    exchanges from the same observation are kept in ``exchanges`` before the executing one.
    """

    start_step: int
    end_step: int
    exchanges: tuple[Exchange, ...]
    start_observation: Observation
    end_observation: Observation
    execution_note: str
    predicted_steps: int
    executed_steps: int
    controller_interrupted: bool = False
    local_safety_hold: bool = False
    notices: tuple[Notice | str, ...] = ()
    """Receipts read as user texts with this interaction (no act call, safety hold), after its exchanges; a text as it is."""

    def summary(self) -> dict[str, Any]:
        """Execution metadata kept when the interaction is folded into a gap."""
        out: dict[str, Any] = {"executed_steps": self.executed_steps, "predicted_steps": self.predicted_steps,
                               "discarded_prediction_steps": self.predicted_steps - self.executed_steps,
                               "execution_note": self.execution_note, "controller_interrupted": self.controller_interrupted}
        if self.local_safety_hold:
            out["local_safety_hold"] = True
        return out


GAP_NOTICE = "Intermediate actions and observations are not shown. Do not infer continuity or task success across this gap."
GAP_SUMMARY_SCOPE = "Reported action intent or execution metadata; not verified visual outcome or task success."


@dataclass(frozen=True)
class TrajectoryGap:
    """An explicit record of omitted history, ``[start, end)`` in steps (or ``[None, None]``)."""

    source: str
    reason: str
    start: int | None
    end: int | None
    episode_id: str | None = None
    chunks: tuple[Mapping[str, Any], ...] = ()
    """Summaries of the omitted chunks (LIVE), with their verbatim execution notes."""
    chunks_listed: int | None = None
    """How many of the latest omitted chunks the summary lists one by one (``gap_summary``); ``None``: every one."""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"source": self.source, "reason": self.reason, "omitted_action_interval": [self.start, self.end],
                               "interval_convention": "[start,end)", "notice": GAP_NOTICE}
        if self.episode_id is not None:
            out["episode_id"] = self.episode_id
        if self.chunks:
            out["summary"] = gap_summary(self.chunks, self.chunks_listed)
            out["summary_scope"] = GAP_SUMMARY_SCOPE
        return out


def gap_summary(chunks: tuple[Mapping[str, Any], ...], listed: int | None = None) -> dict[str, Any]:
    """A gap's summary: every omitted chunk with its note verbatim, or totals and the latest ``listed``.

    ``listed=None`` is the reference harness's format, one entry per omitted chunk, so every
    execution note the model wrote survives in full; at B=5 that text grows with the episode
    (about 300 characters per omitted chunk, 70 KB of gap text by step 5,000). A bound ``listed``
    (the memory selector's ``gap_chunks`` option) keeps the text flat in T: a gap over more than
    ``listed`` chunks gives counts (chunks, executed and discarded steps, interruptions, safety
    holds) and lists only the latest ``listed`` chunks with their notes; the instructions then say
    that earlier notes are not shown. A gap over at most ``listed`` chunks reads as the full form.
    """
    if listed is None or len(chunks) <= listed:
        return {"chunks": [dict(c) for c in chunks]}
    runs = [c.get("execution") or {} for c in chunks]
    return {
        "omitted_chunks": len(chunks),
        "executed_steps": sum(int(r.get("executed_steps", 0)) for r in runs),
        "discarded_prediction_steps": sum(int(r.get("discarded_prediction_steps", 0)) for r in runs),
        "controller_interruptions": sum(bool(r.get("controller_interrupted")) for r in runs),
        "local_safety_holds": sum(bool(r.get("local_safety_hold")) for r in runs),
        "earlier_chunks_not_listed": len(chunks) - listed,
        "chunks": [dict(c) for c in chunks[len(chunks) - listed:]],
    }


# --------------------------------------------------------------------------------------------------
# Model replies and accounting
# --------------------------------------------------------------------------------------------------


@dataclass
class Usage:
    """Provider-neutral token, time and cost accounting for one or more model calls."""

    input_tokens: int = 0
    cached_input_tokens: int = 0
    cache_write_tokens: int = 0
    output_tokens: int = 0
    reasoning_tokens: int = 0
    latency_s: float = 0.0
    cost_usd: float | None = None
    calls: int = 0
    failed_attempts: int = 0
    estimated: bool = False
    """True when token counts are estimates (offline models), not provider figures."""
    note: str | None = None
    """What was wrong with the provider's own figures and what was counted instead; a sum keeps the latest."""

    @property
    def cache_hit_rate(self) -> float | None:
        """Realised cached share of input tokens (``None`` without input)."""
        return self.cached_input_tokens / self.input_tokens if self.input_tokens else None

    def __iadd__(self, other: Usage) -> Usage:
        self.input_tokens += other.input_tokens
        self.cached_input_tokens += other.cached_input_tokens
        self.cache_write_tokens += other.cache_write_tokens
        self.output_tokens += other.output_tokens
        self.reasoning_tokens += other.reasoning_tokens
        self.latency_s += other.latency_s
        if other.cost_usd is not None:
            self.cost_usd = (self.cost_usd or 0.0) + other.cost_usd
        self.calls += other.calls
        self.failed_attempts += other.failed_attempts
        self.estimated = self.estimated or other.estimated
        self.note = other.note or self.note
        return self

    def to_json(self) -> dict[str, Any]:
        return {
            "input_tokens": self.input_tokens, "cached_input_tokens": self.cached_input_tokens,
            "cache_write_tokens": self.cache_write_tokens, "output_tokens": self.output_tokens,
            "reasoning_tokens": self.reasoning_tokens, "latency_s": round(self.latency_s, 6), "cost_usd": self.cost_usd,
            "calls": self.calls, "failed_attempts": self.failed_attempts, "cache_hit_rate": self.cache_hit_rate,
            "estimated": self.estimated, **({"note": self.note} if self.note else {}),
        }


@dataclass
class ModelReply:
    """What a model backend returns for one request.

    Exactly one of ``call`` (an ``act`` tool call, not yet validated) or ``error`` (a
    model-readable reason the reply could not be used: no tool call, two tool calls, ...) is set.
    """

    call: ActCall | None
    usage: Usage
    error: str | None = None
    raw: Any = None
    """The raw provider response (JSON-able), kept for the run directory."""


@dataclass(frozen=True)
class GateJudgment:
    """A gate's typed verdict on executing the next segment of the current plan."""

    approve: bool
    probability: float
    reason: str
    usage: Usage | None = None
    """What producing the judgment cost (a model-backed gate's tokens and latency); never shown to the policy."""
