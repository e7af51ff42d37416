"""Hooks of the example plugin: one memory selector (``memory=gripper_events``; its options are its constructor's)."""

from __future__ import annotations

from collections.abc import Sequence

from roboicl_core import hookimpl
from roboicl_core.contracts import MemorySelection
from roboicl_core.types import Interaction


class GripperEventMemory:
    """Keeps the first B-1 interactions in which a gripper command changed, plus the latest.

    Grasps and releases are where manipulation succeeds or fails, so they make good anchors. The
    chosen anchors never change once chosen, so they stay cacheable for the rest of the episode.

    Options:
        threshold: the change of a gripper command that counts as a grasp or a release
    """

    name = "gripper_events"

    def __init__(self, threshold: float = 0.5) -> None:
        self.threshold = float(threshold)

    def _changed(self, interaction: Interaction) -> bool:
        start = interaction.start_observation.state.arms
        end = interaction.end_observation.state.arms
        return any(abs(end[a].gripper - start[a].gripper) >= self.threshold for a in start)

    def select(self, interactions: Sequence[Interaction], current_step: int, max_steps: int,
               slots: int) -> MemorySelection:
        if not interactions or slots <= 0:
            return MemorySelection(shown=(), stable=())
        anchors = [i for i, it in enumerate(interactions[:-1]) if self._changed(it)][: max(slots - 1, 0)]
        shown = sorted({*anchors, len(interactions) - 1})
        return MemorySelection(shown=tuple(shown), stable=tuple(anchors))

    def max_shown(self, slots: int) -> int:
        return slots

    def max_images(self, slots: int) -> int:  # ImageBudgeted: two per shown one; the latest ends at the current view
        return 2 * slots

    def with_image_budget(self, images: int) -> GripperEventMemory:  # ImageBudgeted: a fixed layout
        return self


@hookimpl
def roboicl_register(registrar):
    registrar.memory("gripper_events", GripperEventMemory)

