"""Rotations and end-effector pose arithmetic (numpy only).

Conventions (shared with ``types``): quaternions are ``[w, x, y, z]`` (Hamilton product), poses are
``[x, y, z, qw, qx, qy, qz]`` in the world frame, and rotation increments are world-frame rotation
vectors, applied on the LEFT (``q_new = exp(r) ⊗ q``). The small-angle rule and the 0.05 norm
tolerance reproduce the reference harness exactly, so recorded ledgers hash the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .types import FloatArray

ArrayLike = Sequence[float] | FloatArray

#: Below this rotation angle the exponential uses ``[1, r/2]`` (then normalises), as the reference does.
SMALL_ANGLE_RAD = 1e-10

#: An accumulated quaternion whose norm strays further than this from 1 is rejected, not repaired.
QUAT_NORM_TOLERANCE = 0.05


def vector_norm(v: FloatArray) -> float:
    """Euclidean norm of a real vector: ``sqrt(v . v)``, what ``np.linalg.norm`` computes, without its dispatch."""
    return math.sqrt(float(v.dot(v)))


def _vec(values: ArrayLike, n: int, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{what} needs {n} numbers, got {arr.size}")
    return arr


def quat_mul(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = _vec(a, 4, "quaternion").tolist()
    bw, bx, by, bz = _vec(b, 4, "quaternion").tolist()
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: ArrayLike) -> FloatArray:
    """The conjugate (the inverse of a unit quaternion)."""
    w, x, y, z = _vec(q, 4, "quaternion").tolist()
    return np.array([w, -x, -y, -z])


def quat_normalize(q: ArrayLike) -> FloatArray:
    """``q / |q|``; a zero or non-finite quaternion raises ``ValueError``."""
    q = _vec(q, 4, "quaternion")
    n = vector_norm(q)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"cannot normalise quaternion {q.tolist()}")
    return q / n


def quat_from_rotvec(r: ArrayLike) -> FloatArray:
    """Unit quaternion of rotation vector ``r`` (axis * angle)."""
    r = _vec(r, 3, "rotation vector")
    theta = vector_norm(r)
    if theta <= SMALL_ANGLE_RAD:
        q = np.empty(4)
        q[0], q[1:] = 1.0, 0.5 * r
        return quat_normalize(q)
    s = math.sin(0.5 * theta) / theta
    return np.concatenate(([math.cos(0.5 * theta)], s * r))


def rotvec_from_quat(q: ArrayLike) -> FloatArray:
    """Rotation vector of ``q`` with angle in ``[0, π]`` (``q`` and ``-q`` give the same answer)."""
    q = quat_normalize(q)
    if q[0] < 0.0:
        q = -q
    v = q[1:]
    s = vector_norm(v)
    if s < 1e-12:
        # sin(θ/2) ≈ θ/2, so r ≈ 2 v; exact to first order and avoids 0/0.
        return 2.0 * v
    angle = 2.0 * math.atan2(s, q[0])
    return v * (angle / s)


def quat_to_mat(q: ArrayLike) -> FloatArray:
    """3x3 rotation matrix of ``q`` (normalised first)."""
    w, x, y, z = quat_normalize(q).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(R: FloatArray) -> FloatArray:
    """Unit quaternion (``w >= 0``) of a 3x3 rotation matrix (Shepperd's method, stable near 180°)."""
    M = np.asarray(R, dtype=float)
    if M.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got shape {M.shape}")
    # Python floats: the same IEEE arithmetic as numpy scalars, without their per-element cost.
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = M.tolist()
    tr = r00 + r11 + r22
    q: ArrayLike
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    q = quat_normalize(q)
    return -q if q[0] < 0.0 else q


def rotvec_between(q_target: ArrayLike, q_prev: ArrayLike) -> FloatArray:
    """World-frame rotation vector taking ``q_prev`` to ``q_target``: rotvec of ``R(q_t) R(q_prev)^-1``."""
    return rotvec_from_quat(quat_mul(quat_normalize(q_target), quat_conj(quat_normalize(q_prev))))


def orientation_error(q1: ArrayLike, q2: ArrayLike) -> float:
    """Angle between two orientations: ``2 acos(min(1, |<q1,q2>| / (|q1||q2|)))`` (radians)."""
    a = _vec(q1, 4, "quaternion")
    b = _vec(q2, 4, "quaternion")
    denom = vector_norm(a) * vector_norm(b)
    if denom <= 0.0:
        raise ValueError("orientation_error needs non-zero quaternions")
    return 2.0 * math.acos(min(1.0, abs(float(np.dot(a, b))) / denom))


def accumulate_pose(pose7: ArrayLike, delta6: ArrayLike) -> FloatArray:
    """Apply one world-frame increment ``[dx, dy, dz, rx, ry, rz]`` to a pose.

    ``p += d`` and ``q = exp(r) ⊗ q``. The product is renormalised; a quaternion whose norm is off
    by more than ``QUAT_NORM_TOLERANCE`` before renormalising means a corrupt pose, so it raises
    ``ValueError`` instead of silently snapping to some rotation.
    """
    pose = _vec(pose7, 7, "pose")
    delta = _vec(delta6, 6, "pose increment")
    q = quat_mul(quat_from_rotvec(delta[3:]), pose[3:])
    n = vector_norm(q)
    if not math.isfinite(n) or abs(n - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(
            f"accumulated quaternion norm {n:.6g} is more than {QUAT_NORM_TOLERANCE} from 1; "
            "the starting pose's quaternion is not a unit quaternion"
        )
    return np.concatenate((pose[:3] + delta[:3], q / n))


def pose_delta(pose_from: ArrayLike, pose_to: ArrayLike) -> FloatArray:
    """The increment that ``accumulate_pose`` turns ``pose_from`` into ``pose_to`` with."""
    a = _vec(pose_from, 7, "pose")
    b = _vec(pose_to, 7, "pose")
    return np.concatenate((b[:3] - a[:3], rotvec_between(b[3:], a[3:])))


def bounded_delta(pose: ArrayLike, goal: ArrayLike, max_translation: float,
                  max_rotation: float) -> tuple[FloatArray, bool]:
    """One step from ``pose`` towards ``goal``: the ``pose_delta``, its translation and rotation
    each scaled down to their bound, and whether this step arrives (both parts within bound)."""
    d = pose_delta(pose, goal)
    dist = vector_norm(d[:3])
    angle = vector_norm(d[3:])
    if dist > max_translation:
        d[:3] *= max_translation / dist
    if angle > max_rotation:
        d[3:] *= max_rotation / angle
    return d, dist <= max_translation and angle <= max_rotation


def wrap_angle(x: ArrayLike) -> FloatArray:
    """Angles wrapped to ``[-π, π)`` (for differences of periodic joints)."""
    return (np.asarray(x, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


__all__ = [
    "QUAT_NORM_TOLERANCE",
    "SMALL_ANGLE_RAD",
    "accumulate_pose",
    "bounded_delta",
    "mat_to_quat",
    "orientation_error",
    "pose_delta",
    "quat_conj",
    "quat_from_rotvec",
    "quat_mul",
    "quat_normalize",
    "quat_to_mat",
    "vector_norm",
    "rotvec_between",
    "rotvec_from_quat",
    "wrap_angle",
]
