"""The ``roboicl_before_act`` hook of the safety-box plugin.

Before a chunk runs, RoboICL calls ``roboicl_before_act(chunk, context)`` on every plugin. This one
accumulates the chunk's world-frame increments from the latest observed end-effector pose of each
arm, exactly as the executor will, and returns a reason if any target of the rows that will be
dispatched leaves the configured box. A returned reason vetoes the whole chunk: nothing moves, and
the model reads the reason in its receipt (``controller_events: [{"type": "action_vetoed", ...}]``)
and replans from the same observation.

The box comes from ``ROBOICL_SAFETY_BOX`` (six numbers ``xmin,ymin,zmin,xmax,ymax,zmax`` in the
embodiment's world frame, metres), optionally limited to some embodiments by
``ROBOICL_SAFETY_BOX_EMBODIMENTS`` (comma-separated names), or from :func:`configure` in code.
Unset, the plugin vetoes nothing. Set but malformed, it raises at the first chunk: a safety check
that cannot be read must stop the run, not let the robot move unchecked.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roboicl_core import hookimpl
from roboicl_core.contracts import ActContext
from roboicl_core.geometry import accumulate_pose
from roboicl_core.types import ActionChunk

ENV_BOX = "ROBOICL_SAFETY_BOX"
ENV_EMBODIMENTS = "ROBOICL_SAFETY_BOX_EMBODIMENTS"


@dataclass(frozen=True)
class SafetyBox:
    """An axis-aligned box for end-effector positions, and the embodiments it applies to (empty: all)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    embodiments: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError("a safety box needs three lower and three upper bounds (x, y, z)")
        if not all(math.isfinite(v) for v in (*self.low, *self.high)):
            raise ValueError(f"safety box bounds must be finite numbers, got {self.low} .. {self.high}")
        if any(lo >= hi for lo, hi in zip(self.low, self.high)):
            raise ValueError(f"safety box lower corner {self.low} must be below the upper corner {self.high} "
                             "on every axis")

    def applies_to(self, embodiment: str) -> bool:
        return not self.embodiments or embodiment in self.embodiments

    def contains(self, position: Sequence[float]) -> bool:
        return all(lo <= p <= hi for p, lo, hi in zip(position, self.low, self.high))

    def describe(self) -> str:
        axes = ", ".join(f"{a} in [{lo:g}, {hi:g}]" for a, lo, hi in zip("xyz", self.low, self.high))
        return f"{axes} m"


_CONFIGURED: SafetyBox | None = None


def configure(box: SafetyBox | None) -> None:
    """Use ``box`` instead of the environment (``None``: back to the environment)."""
    global _CONFIGURED
    _CONFIGURED = box


def active_box() -> SafetyBox | None:
    """The box in force: the configured one, else the one in ``ROBOICL_SAFETY_BOX``, else none."""
    if _CONFIGURED is not None:
        return _CONFIGURED
    text = os.environ.get(ENV_BOX, "").strip()
    if not text:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6:
        raise ValueError(
            f"{ENV_BOX}={text!r} is not a box; set it to six comma-separated numbers "
            f"xmin,ymin,zmin,xmax,ymax,zmax in metres (e.g. {ENV_BOX}=-0.3,-0.4,0.8,0.3,0.4,1.3), or unset it."
        )
    names = tuple(n.strip() for n in os.environ.get(ENV_EMBODIMENTS, "").split(",") if n.strip())
    return SafetyBox(tuple(values[:3]), tuple(values[3:]), names)


def first_exit(box: SafetyBox, chunk: ActionChunk, context: ActContext) -> tuple[int, str, np.ndarray] | None:
    """(row, arm, target position) of the first dispatched target outside ``box``, or ``None``."""
    spec = context.spec
    rows = np.asarray(chunk.rows, dtype=float)
    dispatched = int(context.dispatched_steps)
    for a, arm in enumerate(spec.arms):
        pose = np.asarray(context.state.arms[arm.name].ee_pose, dtype=float)
        block = rows[:dispatched, spec.arm_slice(a)]
        for k, row in enumerate(block):
            pose = accumulate_pose(pose, row[:6])
            if not box.contains(pose[:3]):
                return k, arm.name, pose[:3]
    return None


@hookimpl
def roboicl_before_act(chunk: ActionChunk, context: ActContext) -> str | None:
    box = active_box()
    if box is None or not box.applies_to(context.spec.name):
        return None
    exit_ = first_exit(box, chunk, context)
    if exit_ is None:
        return None
    row, arm, position = exit_
    where = ", ".join(f"{v:.3f}" for v in position)
    return (
        f"safety box: row {row} would take the {arm} end effector to [{where}], outside the allowed box "
        f"({box.describe()}); no row of this chunk was executed. Keep every accumulated target inside the box."
    )
