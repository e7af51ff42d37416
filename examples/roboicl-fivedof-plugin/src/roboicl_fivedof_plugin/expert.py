"""The scripted privileged expert of ``lift_block``: above the block, down, close, lift.

It reads the block's pose from the simulator (privileged: never shown to a model), so it serves both
demonstration recording and ``model=scripted``. Each plan starts from the *observed* grip-point pose
and looks ahead along the script; the next call takes up the script's state after the rows that
really ran (a chunk the guards cut short resumes where the arm is) and moves on past any waypoint the
observed pose has already reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from roboicl_core.geometry import accumulate_pose, bounded_delta, mat_to_quat, pose_delta
from roboicl_core.types import FloatArray

from .tasks import BLOCK_HALF_M, LIFT_M

if TYPE_CHECKING:
    from .arm import FiveDofArm

TURN_RAD = 0.05
"""Rotation per 40 ms step; translation speeds are per waypoint, all inside the published bounds."""
HOVER_Z = 0.12
ARRIVED_M, ARRIVED_RAD = 0.003, 0.03
"""How close the observed pose must be to a waypoint for the script to move on."""


@dataclass(frozen=True)
class Waypoint:
    label: str
    pose: FloatArray
    gripper: float
    speed_m: float
    settle: int = 0
    """Steps to hold once the pose is reached (fingers closing)."""


def topdown_pose(xy: tuple[float, float], z: float, yaw: float) -> FloatArray:
    """Grip point at ``(x, y, z)``, pointing straight down, fingers opening along ``(-sin yaw, cos yaw, 0)``."""
    down, across = np.array([0.0, 0.0, -1.0]), np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    return np.concatenate([xy, [z], mat_to_quat(np.column_stack([down, across, np.cross(down, across)]))])


class LiftBlockExpert:
    """Runs the lift script against a ``FiveDofArm`` (privileged)."""

    def __init__(self, arm: FiveDofArm) -> None:
        self._arm = arm
        self.note = ""
        self.reset()

    def reset(self) -> None:
        lay = self._arm.layout
        xy, yaw = lay.block_xy, lay.block_yaw  # within ±45°: the smallest turn to a parallel grasp
        self._waypoints = (
            Waypoint("move above the block, fingers across it", topdown_pose(xy, HOVER_Z, yaw), 1.0, 0.01),
            Waypoint("lower the open gripper around the block", topdown_pose(xy, BLOCK_HALF_M, yaw), 1.0, 0.004),
            Waypoint("close the gripper on the block", topdown_pose(xy, BLOCK_HALF_M, yaw), 0.0, 0.004, settle=8),
            Waypoint("lift the block", topdown_pose(xy, BLOCK_HALF_M + LIFT_M + 0.03, yaw), 0.0, 0.006),
        )
        self._index, self._arrived_at = 0, -1
        self._trace: list[tuple[int, int]] = []
        """(waypoint, arrival step) after each row of the last plan, from its start."""
        self._plan_step = self._arm.step
        self.note = self._waypoints[0].label

    def _advance(self, pose: FloatArray, step: int) -> None:
        """Move on past the waypoints the observed pose has reached and held for their settle steps."""
        while self._index < len(self._waypoints) - 1:
            wp = self._waypoints[self._index]
            d = pose_delta(pose, wp.pose)
            if np.linalg.norm(d[:3]) > ARRIVED_M or np.linalg.norm(d[3:]) > ARRIVED_RAD:
                return
            if self._arrived_at < 0:
                self._arrived_at = step
            if step - self._arrived_at < wp.settle:
                return
            self._index, self._arrived_at = self._index + 1, -1

    def plan(self, horizon: int) -> FloatArray:
        pose, step = self._arm.ee_pose(), self._arm.step
        if self._trace:
            self._index, self._arrived_at = self._trace[min(step - self._plan_step, len(self._trace) - 1)]
        self._advance(pose, step)
        self.note = self._waypoints[self._index].label
        rows = np.zeros((horizon, 7))
        index, arrived_at, last = self._index, self._arrived_at, len(self._waypoints) - 1
        self._trace, self._plan_step = [(index, arrived_at)], step
        for k in range(horizon):
            wp = self._waypoints[index]
            delta, reached = bounded_delta(pose, wp.pose, wp.speed_m, TURN_RAD)
            pose = accumulate_pose(pose, delta)
            rows[k, :6], rows[k, 6] = delta, wp.gripper
            if reached and index < last:  # look ahead: the next rows already serve the next waypoint
                arrived_at = step + k if arrived_at < 0 else arrived_at
                if step + k + 1 - arrived_at >= wp.settle:
                    index, arrived_at = index + 1, -1
            self._trace.append((index, arrived_at))
        return rows
