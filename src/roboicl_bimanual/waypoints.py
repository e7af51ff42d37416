"""Waypoint scripts' vocabulary: the ``Waypoint`` step, the expert's speeds and top-down pose helpers.

Both the scripts (``scripts.py``) and the expert that runs them (``expert.py``) build on this module,
so neither imports the other.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from roboicl_core.geometry import mat_to_quat, quat_to_mat, wrap_angle

from .suite import ARM_BASE_X, ARM_BASE_Y
from .world import FINGERTIP_DEPTH, POINTING_AXIS, World

#: A goal: ``fn(world, previous_goal) -> link-6 pose``; ``previous_goal`` is the arm's goal in the
#: waypoint before (so relative moves such as "10 cm up from where the grasp was" chain exactly).
PoseFn = Callable[[World, np.ndarray], np.ndarray]

#: Speed limits of the expert (per 40 ms step), well inside the 0.03 m / 0.15 rad action bounds
#: and slow enough for the joint-continuity guard with the ViperX's soft wrist actuators.
FAST = 0.012
SLOW = 0.006
TURN = 0.05
MAX_RETRIES = 3


@dataclass
class Waypoint:
    label: str
    poses: dict[str, PoseFn]
    """Goal of each arm; an arm without one keeps its goal of the waypoint before."""
    grippers: dict[str, float] = field(default_factory=dict)
    speed: float = FAST
    turn: float = TURN
    settle: int = 0
    """Extra rows to hold once every goal is reached (gripper closing, objects settling)."""
    track: bool = False
    """Recompute the goals at every plan call (closed loop on moving objects) instead of once."""
    check: Callable[[World], bool] | None = None
    retry: str | None = None
    aliases: tuple[str, ...] = ()
    """Other labels ``retry`` may name this waypoint by (the parts of a merged waypoint)."""
    skip_when: Callable[[World], bool] | None = None
    """Reached with this true, the script passes over this waypoint and the next ``skip - 1``
    (a recovery sequence that only runs when a ``retry`` jumps to it)."""
    skip: int = 1


# --------------------------------------------------------------------------------------------------
# Orientations and poses
# --------------------------------------------------------------------------------------------------


def base_xy(arm: str) -> np.ndarray:
    return np.array([-ARM_BASE_X if arm == "left" else ARM_BASE_X, ARM_BASE_Y])


def natural_yaw(arm: str, xy: Sequence[float]) -> float:
    """Finger-axis yaw of a top-down gripper whose back faces away from the arm's base."""
    r = np.asarray(xy[:2], float) - base_xy(arm)
    return math.atan2(r[0], -r[1])


def topdown_quat(yaw: float) -> np.ndarray:
    """Gripper pointing down (local x = -z), fingers opening along (cos yaw, sin yaw, 0)."""
    x = np.array([0.0, 0.0, -1.0])
    y = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    return mat_to_quat(np.column_stack([x, y, np.cross(x, y)]))


def grasp_yaw(arm: str, xy: Sequence[float], face_yaw: float, period: float) -> float:
    """The yaw among ``face_yaw + k * period`` closest to the arm's natural yaw at ``xy``."""
    nat = natural_yaw(arm, xy)
    k = round((nat - face_yaw) / period)
    return float(wrap_angle(face_yaw + k * period))


def link6_for_tip(tip: Sequence[float], quat: np.ndarray) -> np.ndarray:
    """Link-6 pose that puts the fingertips at ``tip`` with orientation ``quat``."""
    R = quat_to_mat(quat)
    return np.r_[np.asarray(tip, float) - FINGERTIP_DEPTH * R[:, POINTING_AXIS], quat]


def carried_pose(w: World, arm: str, obj: str, obj_pos: Sequence[float], quat: np.ndarray | None = None) -> np.ndarray:
    """Link-6 pose that brings the held ``obj`` to ``obj_pos`` (its grasp offset read from the sim)."""
    ee = w.ee_pose(arm)
    R_now = quat_to_mat(ee[3:])
    offset_local = R_now.T @ (w.pos(obj) - ee[:3])
    q = ee[3:] if quat is None else quat
    return np.r_[np.asarray(obj_pos, float) - quat_to_mat(q) @ offset_local, q]


def raised(w: World, arm: str, dz: float) -> np.ndarray:
    ee = w.ee_pose(arm).copy()
    ee[2] += dz
    return ee


def with_z(pose: np.ndarray, z: float) -> np.ndarray:
    out = np.array(pose, float)
    out[2] = z
    return out
