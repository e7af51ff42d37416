"""The scripted privileged expert of ``place_cube``: a waypoint script replanned at every call.

It reads the cube and pad positions from the simulator (privileged: never shown to a model), so it
serves both demonstration recording and ``model=scripted``. ``plan(horizon)`` starts from the
*observed* grip-point pose, because the executor accumulates the increments from there, steps
towards the current waypoint within the expert's speed limits and records which waypoint every
planned row belongs to. On the next call it looks up how many rows really ran, so a chunk the
guards cut short resumes where the robot is instead of where the plan hoped it would be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roboicl_core.geometry import accumulate_pose, bounded_delta, mat_to_quat

from .tasks import CUBE_HALF_M

#: Expert speeds per 40 ms step, well inside the 0.03 m / 0.15 rad action bounds; the slow speed
#: near the cube keeps the fingers from knocking it before they close.
FAST_M = 0.012
SLOW_M = 0.005
TURN_RAD = 0.05
HOVER_Z = 0.12
"""Grip-point height for moves above the table (the held cube clears it by 8 cm)."""
GRASP_Z = CUBE_HALF_M
"""Grip-point height of a grasp: the cube's centre."""
RELEASE_Z = CUBE_HALF_M + 0.004
"""Grip-point height at which the held cube is let go, just above its resting height."""


def topdown_quat(yaw: float) -> np.ndarray:
    """Gripper pointing straight down, fingers opening along ``(-sin yaw, cos yaw, 0)``."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    return mat_to_quat(np.column_stack([x, y, np.cross(x, y)]))


@dataclass(frozen=True)
class Waypoint:
    label: str
    pose: np.ndarray
    gripper: float
    speed: float = FAST_M
    settle: int = 0
    """Extra rows to hold once the pose is reached (fingers closing or opening)."""


class PlaceCubeExpert:
    """Runs the pick-and-place script against an ``ExampleArm`` (privileged)."""

    def __init__(self, arm) -> None:
        self._arm = arm
        self.note = ""
        self.reset()

    def reset(self) -> None:
        lay = self._arm.layout
        # Any cube face works for a parallel grasp; the layout's yaw is within ±45°, the smallest turn.
        q = topdown_quat(lay.cube_yaw)
        cube = np.array([*lay.cube_xy])
        pad = np.array([*lay.pad_xy])

        def at(xy: np.ndarray, z: float) -> np.ndarray:
            return np.r_[xy, z, q]

        self._waypoints = (
            Waypoint("move above the cube", at(cube, HOVER_Z), 1.0),
            Waypoint("lower the open gripper around the cube", at(cube, GRASP_Z), 1.0, SLOW_M),
            Waypoint("close the gripper on the cube", at(cube, GRASP_Z), 0.0, SLOW_M, settle=6),
            Waypoint("lift the cube", at(cube, HOVER_Z), 0.0, 0.008),
            Waypoint("carry the cube over the pad", at(pad, HOVER_Z), 0.0),
            Waypoint("lower the cube onto the pad", at(pad, RELEASE_Z), 0.0, SLOW_M),
            Waypoint("open the gripper", at(pad, RELEASE_Z), 1.0, SLOW_M, settle=4),
            Waypoint("move up, clear of the cube", at(pad, HOVER_Z), 1.0),
        )
        self._index, self._settle = 0, 0
        self._trace: list[tuple[int, int]] = []
        self._plan_step = self._arm.step
        self.note = self._waypoints[0].label

    @property
    def done(self) -> bool:
        return self._index >= len(self._waypoints)

    def plan(self, horizon: int) -> np.ndarray:
        executed = self._arm.step - self._plan_step
        if self._trace and executed > 0:
            self._index, self._settle = self._trace[min(executed, len(self._trace) - 1)]
        pose = self._arm.ee_pose()
        rows = np.zeros((horizon, 7))
        index, settle = self._index, self._settle
        trace = [(index, settle)]
        last = len(self._waypoints) - 1
        for k in range(horizon):
            wp = self._waypoints[min(index, last)]
            delta, reached = bounded_delta(pose, wp.pose, wp.speed, TURN_RAD)
            pose = accumulate_pose(pose, delta)
            rows[k, :6] = delta
            rows[k, 6] = wp.gripper
            if reached and index <= last:
                if settle >= wp.settle:
                    index, settle = index + 1, 0
                else:
                    settle += 1
            trace.append((index, settle))
        self._trace = trace
        self._plan_step = self._arm.step
        self.note = self._waypoints[min(self._index, last)].label if not self.done else "done: hold still"
        return rows
