"""``gate=small_steps``: reuse the next plan segment without a model call while the plan only creeps.

A plan whose next rows move less than ``max_step_m`` a step and keep the gripper as it is changes
little that a new look at the scene could correct, so it runs on; a fast move or a grasp goes back to
the model. Proprioception and the plan only: a gate never sees images.
"""

from __future__ import annotations

import numpy as np

from roboicl_core.contracts import GateContext
from roboicl_core.types import GateJudgment


class SmallStepGate:
    """Approves the next segment when its rows are small and hold the gripper.

    Options:
        max_step_m: the largest translation per step (metres) of a segment that may run without a call
        allow_gripper_change: approve segments that change a gripper target too
    """

    name = "small_steps"

    def __init__(self, max_step_m: float = 0.006, allow_gripper_change: bool = False) -> None:
        if max_step_m <= 0:
            raise ValueError(f"gate.max_step_m={max_step_m!r} must be positive")
        self.max_step_m, self.allow_gripper_change = max_step_m, allow_gripper_change

    def judge(self, context: GateContext) -> GateJudgment:
        rows = np.asarray(context.remaining_rows, float)[: context.segment_length]
        if rows.size == 0:
            return GateJudgment(False, 0.0, "no rows left to reuse")
        arms = [rows[:, 7 * a: 7 * a + 7] for a in range(len(context.arm_names))]
        step = max(float(np.linalg.norm(block[:, :3], axis=1).max()) for block in arms)
        if step > self.max_step_m:
            return GateJudgment(False, 0.1, f"the next segment moves {step:.4f} m a step (> {self.max_step_m})")
        done = np.asarray(context.executed_rows, float)
        if not self.allow_gripper_change and done.size:
            previous = [done[-1, 7 * a + 6] for a in range(len(arms))]
            if any(np.any(block[:, 6] != g) for block, g in zip(arms, previous, strict=True)):
                return GateJudgment(False, 0.2, "the next segment changes a gripper target")
        return GateJudgment(True, 0.9, f"small steps (at most {step:.4f} m) with the grippers held")
