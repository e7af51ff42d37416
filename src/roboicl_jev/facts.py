"""What a gate knows, as plain numbers: per-arm tracking, gripper intent and plan position.

Both gates read a ``GateContext`` through these helpers, so the rule-based judge and the question a
text model answers are built from the same facts. Nothing here can reach an image: the context
carries proprioception, tracking residuals, controller events, the plan note and plan rows only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from roboicl_core.contracts import GateContext
from roboicl_core.types import ARM_ACTION_WIDTH

#: Gripper targets closer than this count as the same target (normalised opening).
GRIPPER_TOLERANCE = 0.05


@dataclass(frozen=True)
class ArmFacts:
    """One arm's evidence for reusing the next segment."""

    name: str
    position_error_m: float
    """Largest commanded-vs-observed EE distance over the last segment."""
    orientation_error_rad: float
    gripper_command: float
    """The gripper command in force (proprioception reports the previous command)."""
    planned_gripper: float | None
    """The gripper target of the last executed plan row (``None`` before any row ran)."""
    next_grippers: tuple[float, ...]
    """Gripper targets of the next segment's rows."""
    next_translation_m: float
    """Net EE translation the next segment would command."""

    @property
    def gripper_consistent(self) -> bool:
        """The robot holds the gripper command the plan gave (no override, no hold in between)."""
        return self.planned_gripper is None or abs(self.gripper_command - self.planned_gripper) <= GRIPPER_TOLERANCE

    @property
    def gripper_changes(self) -> bool:
        """The next segment opens or closes this gripper (a grasp or release)."""
        return any(abs(g - self.gripper_command) > GRIPPER_TOLERANCE for g in self.next_grippers)


def arm_names(context: GateContext) -> tuple[str, ...]:
    """Arms in action-row order."""
    return context.arm_names


def next_segment(context: GateContext) -> np.ndarray:
    """The rows the next segment would run (at most ``segment_length``)."""
    rows = np.asarray(context.remaining_rows, dtype=float)
    return rows[: max(0, int(context.segment_length))]


def _worst(tracking: Sequence[Mapping[str, Any]], arm: str, key: str) -> float:
    values = [float(t[arm][key]) for t in tracking if isinstance(t, Mapping) and arm in t and key in t[arm]]
    return max(values) if values else 0.0


def arm_facts(context: GateContext) -> list[ArmFacts]:
    """Per-arm facts; tracking is the worst over the last segment when the loop supplies it."""
    tracking: list[Mapping[str, Any]] = list(context.segment_tracking)
    if context.latest_tracking:
        tracking.append(context.latest_tracking)
    nxt = next_segment(context)
    executed = np.asarray(context.executed_rows, dtype=float)
    out = []
    for i, name in enumerate(arm_names(context)):
        col = ARM_ACTION_WIDTH * i
        grip_col = col + ARM_ACTION_WIDTH - 1
        planned = float(executed[-1, grip_col]) if executed.ndim == 2 and len(executed) else None
        out.append(
            ArmFacts(
                name=name,
                position_error_m=_worst(tracking, name, "position_error_m"),
                orientation_error_rad=_worst(tracking, name, "orientation_error_rad"),
                gripper_command=float(context.state.arms[name].gripper),
                planned_gripper=planned,
                next_grippers=tuple(float(g) for g in nxt[:, grip_col]) if len(nxt) else (),
                next_translation_m=float(np.linalg.norm(nxt[:, col:col + 3].sum(axis=0))) if len(nxt) else 0.0,
            )
        )
    return out


def _r(x: float, n: int = 4) -> float:
    return round(float(x), n)


def question_facts(context: GateContext) -> dict[str, Any]:
    """The typed state a text model judges (JSON-able; proprioception, tracking, plan; no images)."""
    arms = arm_facts(context)
    nxt = next_segment(context)
    return {
        "step": int(context.step),
        "step_limit": int(context.step_limit),
        "execution_note": context.execution_note,
        "controller_events": [dict(e) for e in context.controller_events],
        "plan": {
            "rows_executed": int(len(context.executed_rows)),
            "rows_remaining": int(len(context.remaining_rows)),
            "segment_length": int(context.segment_length),
            "next_segment_rows": [[_r(v, 5) for v in row] for row in nxt],
        },
        "arms": {
            a.name: {
                "ee_pose": [_r(v, 5) for v in context.state.arms[a.name].ee_pose],
                "joints": [_r(v) for v in context.state.arms[a.name].joints],
                "gripper_command": _r(a.gripper_command),
                "planned_gripper_of_last_row": None if a.planned_gripper is None else _r(a.planned_gripper),
                "worst_position_error_m_last_segment": _r(a.position_error_m, 5),
                "worst_orientation_error_rad_last_segment": _r(a.orientation_error_rad, 5),
                "next_segment_grippers": [_r(g, 3) for g in a.next_grippers],
                "next_segment_net_translation_m": _r(a.next_translation_m, 5),
            }
            for a in arms
        },
    }


__all__ = ["ArmFacts", "GRIPPER_TOLERANCE", "arm_facts", "arm_names", "next_segment", "question_facts"]
