"""The ``gripper_events`` memory selector: anchors where the gripper command changed, plus the latest."""

from __future__ import annotations

import numpy as np
from roboicl_example_plugin.plugin import GripperEventMemory

from roboicl_core.contracts import MemorySelector
from roboicl_core.types import ArmState, Interaction, Observation, RobotState


def interaction(start: int, g0: float, g1: float) -> Interaction:
    def obs(step: int, g: float) -> Observation:
        return Observation(step, RobotState({"arm": ArmState(np.zeros(6), g, np.r_[0, 0, 0, 1, 0, 0, 0])}))

    return Interaction(start, start + 5, (), obs(start, g0), obs(start + 5, g1), "note", 5, 5)


def test_anchors_are_the_gripper_changes_and_stay_fixed():
    sel = GripperEventMemory()
    assert isinstance(sel, MemorySelector) and sel.max_shown(4) == 4
    history = [interaction(0, 1, 1), interaction(5, 1, 0), interaction(10, 0, 0), interaction(15, 0, 1),
               interaction(20, 1, 1)]
    chosen = sel.select(history, current_step=25, max_steps=300, slots=4)
    assert chosen.shown == (1, 3, 4) and chosen.stable == (1, 3)
    longer = sel.select([*history, interaction(25, 1, 1)], current_step=30, max_steps=300, slots=4)
    assert longer.stable == chosen.stable and longer.shown == (1, 3, 5)


def test_anchors_are_capped_by_the_slots():
    history = [interaction(5 * i, i % 2, (i + 1) % 2) for i in range(8)]
    chosen = GripperEventMemory().select(history, current_step=40, max_steps=300, slots=3)
    assert chosen.shown == (0, 1, 7) and len(chosen.shown) <= 3
    assert GripperEventMemory().select([], 0, 300, 3).shown == ()
