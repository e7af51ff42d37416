"""The instruction text and the one ``act`` tool a request carries, both from the embodiment spec.

Every number the instructions state (rows per call H, the per-step bounds, the workspace box, the
joint budget, the step limit, the control rate, the image layout) is read from the same
``EmbodimentSpec``, task and memory selector the executor and the request builder use, so the
text cannot drift from what runs. What only an embodiment knows (where its fingertips are, which
axis its gripper points along, how far it reaches, the table height) is in its description or
its tasks' texts, built from the constants its simulator uses. ``tests/test_bounds.py`` and
``tests/test_request_text.py`` render every built-in task's text and check each number.
"""

from __future__ import annotations

from typing import Any

from .grammar import (
    ACT,
    HOLD_ARM_TARGETS,
    HOLD_EFFECT,
    MAX_NOTE_CHARS,
    row_layout,
)
from .images import camera_offsets, mosaic_size
from .types import ARM_ACTION_COLUMNS, CameraCalibration, EmbodimentSpec, TaskSpec

_TRANSLATION, _ROTATION = ARM_ACTION_COLUMNS[0:3], ARM_ACTION_COLUMNS[3:6]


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
    gap_chunks: int | None = None,
) -> str:
    """The system instructions, generated from the embodiment and task (the reference harness's instructions, adapted).

    The task's own text (instruction, description, rubric) is the first user message of the fixed
    prefix, as in the reference; here the task contributes its bound overrides and name. With
    ``plan_rows`` above ``horizon`` the model predicts a longer plan of which ``horizon`` rows run
    per segment (action reuse); ``None`` or ``horizon`` keeps the one-segment text unchanged.
    ``gap_chunks`` is the memory selector's gap listing (``memory.gap_listing``): the text says
    which execution notes a gap keeps.
    """
    spec = spec.for_task(task)
    return "\n\n".join([
        *_robot_rules(spec, task),
        *_action_rules(spec, horizon, plan_rows, step_limit),
        *_context_rules(train, gap_chunks),
        _continuity_rule(spec),
        _images_rule(spec),
        *_calibration_rule(spec, calibration, train),
    ])


def _robot_rules(spec: EmbodimentSpec, task: TaskSpec) -> list[str]:
    """Who the model is, the controlled point (the frame the IK moves), the gripper and the row layout."""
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
    return [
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
        "Keep configuration continuity and a margin from full extension.",
        "Gripper values are normalised opening targets: 0 fully closed, 1 fully open; keep 0 while holding "
        f"an object. This is position control, not force control. The reported gripper state ({grip_keys}) "
        "is the previous command, not the measured aperture, so judge whether an object is held from the images.",
        f"Each action row has {d_a} numbers: {row_layout(spec)}, at most six decimals. "
        f"robot_state keys per arm: {state_keys}.",
    ]


def _action_rules(spec: EmbodimentSpec, horizon: int, plan_rows: int | None, step_limit: int) -> list[str]:
    """The action space, the per-step bounds, the workspace, rows per call, the rate and the receipts."""
    return [
        f"Action space: per arm, [{', '.join(_TRANSLATION)}] is a world-frame translation increment in metres and "
        f"[{', '.join(_ROTATION)}] a world-frame rotation-vector increment in radians (axis times angle, not Euler "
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


def _gap_notes_rule(gap_chunks: int | None) -> str:
    """Which execution notes a LIVE gap keeps: all of them, or the latest ``gap_chunks`` (``types.gap_summary``)."""
    if gap_chunks is None:
        return ("A LIVE gap's summary lists every omitted chunk with its execution metadata and its "
                "execution_note verbatim.")
    latest = "none of them" if gap_chunks == 0 else f"only the latest {gap_chunks}"
    return (f"A LIVE gap's summary lists {latest} of its omitted chunks with execution metadata and "
            "execution_note verbatim; when it omits more, it also gives totals over all of them (omitted_chunks, "
            "executed and discarded steps, interruptions, safety holds) and the execution_note of each earlier "
            "chunk is not shown (earlier_chunks_not_listed counts them).")


def _context_rules(train: bool, gap_chunks: int | None) -> list[str]:
    """How to read TRAIN examples, retained LIVE chunks and gaps."""
    rules: list[str] = []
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
        f"success. {_gap_notes_rule(gap_chunks)} "
        '<OBSERVATION_END step="N"/> closes one observation\'s views and never means the episode ended. '
        "Use the latest LIVE observation for current geometry."
    )
    return rules


def _continuity_rule(spec: EmbodimentSpec) -> str:
    """The joint-continuity guard, the joint budget a row's translation and rotation share, the hold."""
    limit = _fmt(spec.max_joint_step_rad)
    return (
        "Before each LIVE step the controller solves inverse kinematics and rejects a solution whose joint "
        f"change exceeds {limit} rad relative to the observed joints or to the "
        "previous accepted target. A rejected step moves no arm and no gripper, and the rest of the chunk "
        "is discarded; replan with smaller increments. The per-step bounds on translation and rotation "
        f"are checked separately, but within one row they share this {limit} rad joint budget: a row with "
        f"both near their bounds can move one joint (often a wrist joint) by more than {limit} rad and be "
        "refused although each bound holds, so when a row needs both, scale both down. "
        "The receipt's largest_admissible_scale is the "
        "factor by which the refused row would have passed (0: even holding still jumps, so replan from "
        "the latest observation). A target the arm cannot reach is refused with its "
        "nearest_reachable_position_m. After repeated refusals the controller makes a one-step local "
        f"safety hold and says why: it commands {HOLD_ARM_TARGETS}. {HOLD_EFFECT} "
        f"({_fmt(spec.max_translation_m)} m)."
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
    lo: tuple[float | None, ...] | None
    hi: tuple[float | None, ...] | None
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
        f"Workspace box for {who} EE target (world frame, metres): {ranges}. The box bounds the "
        "controlled point (the position in ee_pose), not the fingertips: the robot description says how "
        "far the fingertips reach beyond it. A row whose accumulated "
        "target leaves the box is refused with the nearest admissible position; the rows before it run. "
        "The box is a safety limit, not the reach: a target inside it can still be out of reach and "
        "refused as unreachable."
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
