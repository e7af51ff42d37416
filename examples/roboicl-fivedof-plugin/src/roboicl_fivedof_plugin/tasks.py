"""The fivedof arm's task as a public ``TaskSpec`` plus its seeded layouts (numpy only, no simulator).

Kept free of mujoco so that ``python -m roboicl_core plugins`` lists the task without loading physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roboicl_core.types import Stage, TaskSpec

EMBODIMENT = "fivedof"

BLOCK_HALF_M = 0.02
"""Half the edge of the blue block (a 4 cm cube)."""
LIFT_M = 0.05
"""How far above its resting height the held block must be for the lift stage."""

LIFT_BLOCK = TaskSpec(
    name="lift_block",
    embodiment=EMBODIMENT,
    category="Precision",
    instruction="Pick up the blue block and lift it.",
    description=(
        "A blue 4 cm block lies on the table in front of the arm, at a different place and turned by "
        "a different angle on every layout. Grasp it between the fingers from above and lift it at "
        "least 5 cm off the table."
    ),
    stages=(
        Stage("reach", 30, "the open gripper surrounds the blue block"),
        Stage("grasp", 60, "the blue block is held between both fingers"),
        Stage("lift", 100, "the held block is at least 5 cm above the table"),
    ),
    step_limit=200,
    comment="Third-party example task of a 5-joint arm: a top-down grasp at the block's yaw.",
)

TASKS: tuple[TaskSpec, ...] = (LIFT_BLOCK,)


@dataclass(frozen=True)
class Layout:
    """Where the block starts: its table-plane position (metres) and yaw (radians)."""

    index: int
    block_xy: tuple[float, float]
    block_yaw: float


def make_layout(index: int) -> Layout:
    """Layout ``index``; the same index always gives the same scene (seeds do not change it)."""
    rng = np.random.default_rng([int(index) % 2**32, 0x5D0F])
    x, y = rng.uniform(0.26, 0.38), rng.uniform(-0.14, 0.14)
    return Layout(int(index), (float(x), float(y)), float(rng.uniform(-math.pi / 4, math.pi / 4)))
