"""The example arm's task as a public ``TaskSpec`` plus its seeded layouts (numpy only, no simulator).

``plugin`` hooks register ``TASKS``; the simulator side (``arm``) and the expert read ``Layout``.
Keeping this module free of mujoco lets ``python -m roboicl_core plugins`` list the task without
loading a physics engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roboicl_core.types import Stage, TaskSpec

EMBODIMENT = "example_arm"

CUBE_HALF_M = 0.02
"""Half the edge of the red cube (a 4 cm cube)."""
PAD_RADIUS_M = 0.05
PLACE_TOLERANCE_M = 0.035
"""Largest distance (in the table plane) between cube and pad centres that counts as placed."""
MIN_CUBE_PAD_DISTANCE_M = 0.15
"""Cube and pad never start closer than this, so every demonstration carries the cube somewhere."""

PLACE_CUBE = TaskSpec(
    name="place_cube",
    embodiment=EMBODIMENT,
    category="Long-Horizon",
    instruction="Pick up the red cube and put it down on the green pad.",
    description=(
        "A red 4 cm cube and a flat green pad lie on the table in front of the arm, at different "
        "places on every layout. Grasp the cube, carry it over the pad, set it down on the pad and "
        "open the gripper. The cube counts as placed when its centre is within 3.5 cm of the pad's "
        "centre, it rests on the table and no finger touches it."
    ),
    stages=(
        Stage("reach", 25, "the open gripper surrounds the red cube"),
        Stage("grasp", 50, "the red cube is held between both fingers"),
        Stage("lift", 75, "the held cube is at least 4 cm above the table"),
        Stage("place", 100, "the cube rests on the green pad and the gripper has let go of it"),
    ),
    step_limit=300,
    comment="Example plugin task: a pick-and-place with four staged scores.",
)

TASKS: tuple[TaskSpec, ...] = (PLACE_CUBE,)
TASKS_BY_NAME = {t.name: t for t in TASKS}


@dataclass(frozen=True)
class Layout:
    """Where the cube and the pad start: table-plane positions (metres) and the cube's yaw."""

    index: int
    cube_xy: tuple[float, float]
    cube_yaw: float
    pad_xy: tuple[float, float]


def make_layout(index: int) -> Layout:
    """Layout ``index``; the same index always gives the same scene (seeds do not change it)."""
    rng = np.random.default_rng([int(index) % 2**32, 0xA7])
    cube = np.array([rng.uniform(0.30, 0.46), rng.uniform(-0.16, 0.16)])
    # Rejection sampling: a pad too close to the cube would make a demonstration too short to give
    # J=12 windows and would let a barely-moved cube count as placed.
    while True:
        pad = np.array([rng.uniform(0.28, 0.48), rng.uniform(-0.20, 0.20)])
        if np.linalg.norm(pad - cube) >= MIN_CUBE_PAD_DISTANCE_M:
            break
    yaw = float(rng.uniform(-math.pi / 4, math.pi / 4))
    return Layout(int(index), (float(cube[0]), float(cube[1])), yaw, (float(pad[0]), float(pad[1])))
