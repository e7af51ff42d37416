"""Serial-chain forward kinematics and damped-least-squares IK on pinocchio.

pinocchio 2.7.0 (the last release that resolves beside numpy<2) has no MJCF parser, so
``KinematicChain.from_mujoco`` rebuilds the chain from a loaded ``mujoco.MjModel``: every hinge (or
slide) on the path root -> tip becomes a pinocchio joint placed where MuJoCo places it, and the
bodies above the root are frozen at ``qpos0``. ``from_urdf`` reads a URDF and locks every joint that
is not in the chain. Either way the chain answers in the WORLD frame. ``tip_offset`` moves the
controlled point off the tip body (a fingertip or tool centre point that is no body): it becomes a
pinocchio operational frame fixed in the tip body's frame, so FK, Jacobians and IK all act on it.

The IK iterates damped least squares with adaptive damping from the previous target until the
tolerance (a per-step increment converges in 2-4 iterations; at most ``MAX_ITERATIONS``); a solve
that ends outside the success bounds is reported as ``IKResult(success=False)`` with the closest pose
it reached, never raised, because the executor turns it into a receipt.

An arm with fewer than six joints cannot meet every pose; ``axis_weights`` (per task axis, in world
or tip axes) and ``position_priority`` (orientation solved in the null space of the position task)
let it reach the position exactly and the orientation as well as it can. Without them the solve is
the plain one, bit for bit.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from .geometry import ArrayLike, mat_to_quat, quat_normalize, quat_to_mat
from .types import FloatArray, IKResult

# MuJoCo joint type codes (mjtJoint); spelled out because the core never imports mujoco.
_MJ_FREE, _MJ_BALL, _MJ_SLIDE, _MJ_HINGE = 0, 1, 2, 3

#: Default bounds for ``IKResult.success``: a per-step target missed by less than this still tracks.
DEFAULT_SUCCESS_POSITION_M = 5e-3
DEFAULT_SUCCESS_ROTATION_RAD = 0.05
#: Most solver iterations per target; it stops as soon as the tolerance is met.
MAX_ITERATIONS = 20
#: Position-only steps that follow each step of a position-priority solve (see _position_corrected).
POSITION_CORRECTIONS = 4

_TIP_FRAME = "roboicl_tip"

_Look = tuple[FloatArray, tuple[float, ...], float, float, pin.SE3]
"""What the solver learns at one configuration: error, merit, position and rotation error, pose."""


def _se3(quat_wxyz: ArrayLike, pos: ArrayLike) -> pin.SE3:
    return pin.SE3(quat_to_mat(quat_wxyz), np.asarray(pos, dtype=float))


def _offset_se3(offset: ArrayLike) -> pin.SE3:
    """A tip offset, ``[x, y, z]`` or ``[x, y, z, qw, qx, qy, qz]``, as a placement."""
    v = np.asarray(offset, dtype=float).reshape(-1)
    if v.shape not in ((3,), (7,)) or not np.all(np.isfinite(v)) or (v.size == 7 and not np.any(v[3:])):
        raise ValueError(
            f"tip_offset needs [x, y, z] or [x, y, z, qw, qx, qy, qz] (finite, a non-zero quaternion), "
            f"got {np.asarray(offset).tolist()}"
        )
    return _se3(quat_normalize(v[3:]) if v.size == 7 else [1.0, 0.0, 0.0, 0.0], v[:3])


class KinematicChain:
    """One arm: ``nq`` joints (in ``joint_names`` order), their limits, and a world-frame tip.

    Build it with ``from_mujoco`` or ``from_urdf``; joint vectors passed in and out always follow
    ``joint_names``, whatever order the underlying pinocchio model keeps them in.
    """

    def __init__(
        self,
        model: pin.Model,
        frame_id: int,
        joint_names: Sequence[str],
        *,
        q_offset: ArrayLike | None = None,
        lower: ArrayLike | None = None,
        upper: ArrayLike | None = None,
        periodic: Sequence[bool] | None = None,
        success_position_m: float = DEFAULT_SUCCESS_POSITION_M,
        success_rotation_rad: float = DEFAULT_SUCCESS_ROTATION_RAD,
        axis_weights: ArrayLike | None = None,
        weight_frame: str = "world",
        position_priority: bool = False,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.frame_id = int(frame_id)
        self.joint_names: tuple[str, ...] = tuple(joint_names)
        self.nq = len(self.joint_names)
        if model.nq != self.nq or model.nv != self.nq:
            raise ValueError(
                f"the pinocchio model has nq={model.nq}, nv={model.nv} but {self.nq} joint names were "
                "given; every chain joint must be one revolute or prismatic degree of freedom"
            )
        pin_names = [model.names[j] for j in range(1, model.njoints)]
        missing = [n for n in self.joint_names if n not in pin_names]
        if missing:
            raise ValueError(f"joints {missing} are not in the kinematic chain {pin_names}")
        # _order[k] = index (in joint_names order) of the k-th pinocchio coordinate.
        self._order: NDArray[np.int_] = np.array([self.joint_names.index(n) for n in pin_names], dtype=int)
        self._q_offset: FloatArray = (
            np.zeros(self.nq) if q_offset is None else np.asarray(q_offset, dtype=float).copy()
        )
        self.lower: FloatArray = (
            model.lowerPositionLimit[np.argsort(self._order)] + self._q_offset
            if lower is None
            else np.asarray(lower, dtype=float).copy()
        )
        self.upper: FloatArray = (
            model.upperPositionLimit[np.argsort(self._order)] + self._q_offset
            if upper is None
            else np.asarray(upper, dtype=float).copy()
        )
        self.periodic: NDArray[np.bool_] = (
            np.zeros(self.nq, dtype=bool) if periodic is None else np.asarray(periodic, dtype=bool)
        )
        """Joints without limits whose differences wrap at 2π (continuity checks use it)."""
        self.success_position_m = float(success_position_m)
        self.success_rotation_rad = float(success_rotation_rad)
        self._eye6 = np.eye(6)
        # The limits in pinocchio's coordinate order, for the solver; the limits are fixed once built.
        self.lower.setflags(write=False)
        self.upper.setflags(write=False)
        self._pin_lower = (self.lower - self._q_offset)[self._order]
        self._pin_upper = (self.upper - self._q_offset)[self._order]
        self._set_task_weighting(axis_weights, weight_frame, position_priority)
        limit_blas_threads()

    def _set_task_weighting(self, axis_weights: ArrayLike | None, weight_frame: str,
                            position_priority: bool) -> None:
        """Check and keep the weighted solve's settings; ``_weighted`` is False for the plain solve."""
        if weight_frame not in ("world", "tip"):
            raise ValueError(f"weight_frame={weight_frame!r} is not valid; use 'world' or 'tip'")
        self.weight_frame = weight_frame
        self.position_priority = bool(position_priority)
        self.axis_weights: FloatArray | None = None
        """Weights of the task axes ``[x, y, z, rx, ry, rz]`` (``weight_frame`` axes); None: all 1."""
        if axis_weights is not None:
            w = np.asarray(axis_weights, dtype=float).reshape(-1)
            if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w[:3] > 0):
                raise ValueError(
                    f"axis_weights needs 6 finite numbers >= 0 [x, y, z, rx, ry, rz] with at least one "
                    f"position weight above 0, got {np.asarray(axis_weights).tolist()}"
                )
            self.axis_weights = w
            self.axis_weights.setflags(write=False)
        self._weighted = self.axis_weights is not None or self.position_priority
        w = np.ones(6) if self.axis_weights is None else self.axis_weights
        self._sqrt_w: FloatArray = np.sqrt(w)
        self._mask: FloatArray = (w > 0).astype(float)  # the axes whose error counts for success

    # ---------------------------------------------------------------------------------------------
    # Builders
    # ---------------------------------------------------------------------------------------------

    @classmethod
    def from_mujoco(
        cls,
        model: Any,
        root_body: str,
        tip_body: str,
        joint_names: Sequence[str] | None = None,
        tip_offset: ArrayLike | None = None,
        **kwargs: Any,
    ) -> KinematicChain:
        """The chain ``root_body -> tip_body`` of a loaded ``mujoco.MjModel``; FK is in MuJoCo's world.

        ``joint_names`` selects (and orders) the chain joints the IK moves; by default every hinge
        and slide on the path. Unselected joints on the path stay at ``qpos0``. ``tip_offset``
        (``[x, y, z]`` or ``[x, y, z, qw, qx, qy, qz]`` in ``tip_body``'s frame, a site's
        ``site_pos``/``site_quat`` for instance) makes that fixed pose the controlled point.
        """
        root_id = _mj_body_id(model, root_body)
        path = _mj_body_path(model, root_id, _mj_body_id(model, tip_body), root_body, tip_body)
        base = _mj_static_base(model, root_id)
        joint_names = _mj_chain_joints(model, path, joint_names, root_body, tip_body)

        pm = pin.Model()
        parent_joint = 0
        pending = base  # placement of the current body frame relative to parent_joint's frame
        offsets: dict[str, float] = {}
        limits: dict[str, tuple[float, float]] = {}
        periodic: dict[str, bool] = {}
        for b in path:
            pending = pending * _se3(model.body_quat[b], model.body_pos[b])
            adr, num = int(model.body_jntadr[b]), int(model.body_jntnum[b])
            for j in range(adr, adr + num):
                name = model.joint(j).name
                if name not in joint_names:
                    continue  # frozen at qpos0, where every MuJoCo joint is the identity
                jtype = int(model.jnt_type[j])
                jmodel = _mj_pin_joint(model, j, name)
                # MuJoCo rotates a hinge about an axis through jnt_pos (body frame) by qpos - qpos0.
                anchor = pin.SE3(np.eye(3), np.asarray(model.jnt_pos[j], dtype=float))
                parent_joint = pm.addJoint(parent_joint, jmodel, pending * anchor, name)
                pending = anchor.inverse()
                offsets[name] = float(model.qpos0[int(model.jnt_qposadr[j])])
                limited = bool(model.jnt_limited[j])
                lo, hi = (float(v) for v in model.jnt_range[j]) if limited else (-np.inf, np.inf)
                limits[name] = (lo, hi)
                periodic[name] = (not limited) and jtype == _MJ_HINGE
        if tip_offset is not None:
            pending = pending * _offset_se3(tip_offset)
        pm.addFrame(pin.Frame(_TIP_FRAME, parent_joint, 0, pending, pin.FrameType.OP_FRAME))
        pin_order = [pm.names[j] for j in range(1, pm.njoints)]
        if sorted(pin_order) != sorted(joint_names):
            raise ValueError(f"joint_names {joint_names} repeat a joint or miss one of {pin_order}")
        lower = [limits[n][0] for n in joint_names]
        upper = [limits[n][1] for n in joint_names]
        # Pinocchio's own limits are in its angle convention (qpos - qpos0), in its joint order.
        pm.lowerPositionLimit = np.array([limits[n][0] - offsets[n] for n in pin_order])
        pm.upperPositionLimit = np.array([limits[n][1] - offsets[n] for n in pin_order])
        return cls(
            pm,
            pm.getFrameId(_TIP_FRAME),
            joint_names,
            q_offset=[offsets[n] for n in joint_names],
            lower=lower,
            upper=upper,
            periodic=[periodic[n] for n in joint_names],
            **kwargs,
        )

    @classmethod
    def from_urdf(
        cls,
        path: str,
        tip_frame: str,
        base_pose: ArrayLike | None = None,
        joint_names: Sequence[str] | None = None,
        tip_offset: ArrayLike | None = None,
        **kwargs: Any,
    ) -> KinematicChain:
        """The chain to ``tip_frame`` of a URDF; ``base_pose`` (pose7) places the URDF root in the world.

        Joints not in ``joint_names`` (by default: every joint not on the path to the tip, such as
        gripper fingers) are locked at their neutral position. ``tip_offset`` (as for
        ``from_mujoco``, in ``tip_frame``'s axes) makes a pose fixed to ``tip_frame`` the controlled point.
        """
        try:
            full = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"cannot read URDF {path!r}: {exc}") from exc
        fid = full.getFrameId(tip_frame)
        if fid >= full.nframes:
            names = [f.name for f in full.frames]
            raise ValueError(f"frame {tip_frame!r} is not in {path!r}; frames are {names}")
        path_joints = []
        frame = full.frames[fid]
        j = int(getattr(frame, "parentJoint", None) or frame.parent)  # pin 3 renamed it
        while j != 0:
            path_joints.append(j)
            j = int(full.parents[j])
        path_joints.reverse()
        if joint_names is None:
            joint_names = [full.names[j] for j in path_joints]
        joint_names = list(joint_names)
        path_names = [full.names[j] for j in path_joints]
        unknown = [n for n in joint_names if n not in path_names]
        if unknown:
            raise ValueError(f"joints {unknown} are not on the path to {tip_frame!r}: {path_names}")
        if not joint_names:
            raise ValueError(f"frame {tip_frame!r} is fixed to the URDF root; no joint moves it")
        lock = [j for j in range(1, full.njoints) if full.names[j] not in joint_names]
        model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        if base_pose is not None:
            bp = np.asarray(base_pose, dtype=float).reshape(-1)
            if bp.shape != (7,):
                raise ValueError("base_pose needs 7 numbers [x, y, z, qw, qx, qy, qz]")
            base = _se3(quat_normalize(bp[3:]), bp[:3])
            for j in range(1, model.njoints):
                if model.parents[j] == 0:
                    model.jointPlacements[j] = base * model.jointPlacements[j]
        for j in range(1, model.njoints):
            if model.joints[j].nq != 1:
                raise ValueError(
                    f"joint {model.names[j]!r} has {model.joints[j].nq} configuration numbers; "
                    "continuous (unbounded) URDF joints are not supported, give them limits"
                )
        fid = model.getFrameId(tip_frame)
        if tip_offset is not None:
            frame = model.frames[fid]
            fid = model.addFrame(pin.Frame(_TIP_FRAME, int(getattr(frame, "parentJoint", None) or frame.parent),
                                           fid, frame.placement * _offset_se3(tip_offset), pin.FrameType.OP_FRAME))
        return cls(model, fid, joint_names, **kwargs)

    # ---------------------------------------------------------------------------------------------
    # Kinematics
    # ---------------------------------------------------------------------------------------------

    def _to_pin(self, q: ArrayLike) -> FloatArray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.nq,):
            raise ValueError(f"joint vector needs {self.nq} numbers {self.joint_names}, got {q.size}")
        return (q - self._q_offset)[self._order]

    def _from_pin(self, qp: FloatArray) -> FloatArray:
        q = np.empty(self.nq)
        q[self._order] = qp
        return q + self._q_offset

    def _placement(self, qp: FloatArray) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, qp)
        return pin.updateFramePlacement(self.model, self.data, self.frame_id)

    def fk(self, q: ArrayLike) -> FloatArray:
        """World pose ``[x, y, z, qw, qx, qy, qz]`` of the tip at joint positions ``q``."""
        M = self._placement(self._to_pin(q))
        return np.concatenate((M.translation, mat_to_quat(M.rotation)))

    def clip(self, q: ArrayLike) -> FloatArray:
        """``q`` clipped to the joint limits."""
        # np.clip's definition, without its dispatch (a third of a solve's clipping cost).
        return np.minimum(np.maximum(np.asarray(q, dtype=float), self.lower), self.upper)

    def _look(self, qp: FloatArray, p_t: FloatArray, R_t: FloatArray) -> _Look:
        """The pose error at ``qp`` (leaving the Jacobians computed): e, merit, position, rotation, pose."""
        pin.computeJointJacobians(self.model, self.data, qp)
        M = pin.updateFramePlacement(self.model, self.data, self.frame_id)
        e = np.empty(6)
        e[:3] = p_t - M.translation
        e[3:] = pin.log3(R_t @ M.rotation.T)
        pe, re = math.sqrt(e[:3] @ e[:3]), math.sqrt(e[3:] @ e[3:])
        return e, (math.hypot(pe, _ROTATION_WEIGHT * re),), pe, re, M

    def _task_axes(self, v: FloatArray, M: pin.SE3) -> FloatArray:
        """A world-aligned error (6,) or Jacobian (6, n) in the weight frame's axes."""
        if self.weight_frame == "world":
            return v
        Rt = M.rotation.T
        return np.concatenate((Rt @ v[:3], Rt @ v[3:]))

    def _look_weighted(self, qp: FloatArray, p_t: FloatArray, R_t: FloatArray, floor_m: float) -> _Look:
        """``_look`` for the weighted solve: the errors count only axes of weight > 0.

        Its merit is lexicographic under ``position_priority``: position first (any position below
        ``floor_m`` ranks equal), then the weighted rotation error.
        """
        e, _, _, _, M = self._look(qp, p_t, R_t)
        et = self._task_axes(e, M)
        masked, weighted = et * self._mask, et * self._sqrt_w
        pe, re = math.sqrt(masked[:3] @ masked[:3]), math.sqrt(masked[3:] @ masked[3:])
        wpe, wre = math.sqrt(weighted[:3] @ weighted[:3]), math.sqrt(weighted[3:] @ weighted[3:])
        merit = (max(wpe, floor_m), wre) if self.position_priority else (math.hypot(wpe, _ROTATION_WEIGHT * wre),)
        return e, merit, pe, re, M

    def _dls_step(self, J: FloatArray, e: FloatArray, M: pin.SE3, lam: float, qp: FloatArray,
                  rest: FloatArray | None, posture_gain: float) -> FloatArray:
        """The plain damped-least-squares step, with the posture term in the Jacobian's null space."""
        pinv = J.T @ np.linalg.inv(J @ J.T + lam * lam * self._eye6)
        step: FloatArray = pinv @ e
        if rest is not None:
            step = step + (np.eye(len(qp)) - pinv @ J) @ (posture_gain * (rest - qp))
        return step

    def _weighted_step(self, J: FloatArray, e: FloatArray, M: pin.SE3, lam: float, qp: FloatArray,
                       rest: FloatArray | None, posture_gain: float) -> FloatArray:
        """The weighted step; under ``position_priority`` the rotation task lives in the null space of
        the position task (Siciliano and Slotine's task priority, both levels damped)."""
        Jt = self._sqrt_w[:, None] * self._task_axes(J, M)
        et = self._sqrt_w * self._task_axes(e, M)
        n = len(qp)
        if not self.position_priority:
            pinv = Jt.T @ np.linalg.inv(Jt @ Jt.T + lam * lam * self._eye6)
            step: FloatArray = pinv @ et
            null = np.eye(n) - pinv @ Jt
        else:
            eye3 = self._eye6[:3, :3]
            Jp, Jr = Jt[:3], Jt[3:]
            Pp = Jp.T @ np.linalg.inv(Jp @ Jp.T + lam * lam * eye3)
            primary = Pp @ et[:3]
            N1 = np.eye(n) - Pp @ Jp
            JrN = Jr @ N1
            Pr = JrN.T @ np.linalg.inv(JrN @ JrN.T + lam * lam * eye3)
            step = np.asarray(primary + N1 @ (Pr @ (et[3:] - Jr @ primary)), dtype=float)
            null = N1 @ (np.eye(n) - Pr @ JrN)
        if rest is not None:
            step = step + null @ (posture_gain * (rest - qp))
        return step

    def _position_corrected(self, qp: FloatArray, looked: _Look, look: Callable[[FloatArray], _Look],
                            lam: float, floor_m: float) -> tuple[FloatArray, _Look]:
        """``qp`` after up to ``POSITION_CORRECTIONS`` position-only Gauss-Newton steps (damping ``lam``).

        A rotation step in the position task's null space still moves the position to second
        order; taking that back before the step is judged lets the rotation move in full steps
        while the position stays put.
        """
        for _ in range(POSITION_CORRECTIONS):
            e, _, pe, _, M = looked
            if pe < floor_m:
                break
            J = pin.getFrameJacobian(self.model, self.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            Jp = (self._sqrt_w[:, None] * self._task_axes(J, M))[:3]
            ep = (self._sqrt_w * self._task_axes(e, M))[:3]
            step = Jp.T @ np.linalg.solve(Jp @ Jp.T + lam * lam * self._eye6[:3, :3], ep)
            qp = np.minimum(np.maximum(qp + step, self._pin_lower), self._pin_upper)
            looked = look(qp)
        return qp, looked

    def solve(
        self,
        target_pose7: ArrayLike,
        q_seed: ArrayLike,
        iterations: int = MAX_ITERATIONS,
        damping: float = 1e-2,
        tol_pos: float = 1e-4,
        tol_rot: float = 1e-3,
        posture: ArrayLike | None = None,
        posture_gain: float = 0.05,
    ) -> IKResult:
        """Damped least squares towards a world pose, from ``q_seed``, within the joint limits.

        Each iteration solves ``(J Jᵀ + λ² I) y = e`` with ``J`` the tip Jacobian in
        LOCAL_WORLD_ALIGNED axes and ``e = [p* - p, log3(R* Rᵀ)]``, clips to the limits, and keeps
        the step only if it lowers the error (Levenberg-Marquardt: λ halves after a kept step and
        grows fourfold after a refused one). It stops at the tolerance or after ``iterations``
        tries; a per-step target from a warm start converges in 2-4. With ``posture`` (a rest
        configuration), a redundant arm also moves a ``posture_gain`` fraction towards it inside
        the Jacobian's null space, so long motions do not drift into awkward configurations.
        A target the arm cannot reach ends with ``success=False`` and ``reached_pose`` the closest
        pose the solve found. Building a chain limits BLAS to one thread
        (``limit_blas_threads``): OpenBLAS threads on 6x6 matrices cost more than the algebra.

        With ``axis_weights`` the rows of ``J`` and ``e`` are scaled by the square roots of the
        weights (in ``weight_frame`` axes), and an axis of weight 0 is left free: its error is not
        reported and does not count for success. With ``position_priority`` the position is solved
        first and the rotation in what freedom remains; a step is kept when it lowers the position
        error, or keeps it below ``tol_pos / 100`` and lowers the rotation error; the solve stops
        once the position is within ``tol_pos / 100`` and the rotation is within ``tol_rot`` or
        gains less than ``tol_rot / 100`` a step, and success counts the position only (the
        rotation error left is reported).
        """
        seed = np.asarray(q_seed, dtype=float).reshape(-1)
        if seed.shape != (self.nq,):
            raise ValueError(f"q_seed needs {self.nq} numbers {self.joint_names}, got {seed.size}")
        seed = self.clip(seed)
        target = np.asarray(target_pose7, dtype=float).reshape(-1)
        numbers = target.tolist()
        if (
            target.shape != (7,)
            or not all(map(math.isfinite, numbers))
            or not any(numbers[3:])
            or not all(map(math.isfinite, seed.tolist()))
        ):
            return IKResult(q=seed, success=False, position_error_m=float("inf"),
                            rotation_error_rad=float("inf"), iterations=0)
        p_t = target[:3]
        R_t = quat_to_mat(target[3:])
        lo, hi = self._pin_lower, self._pin_upper
        rest = None
        if posture is not None and self.nq > 6:
            rest = self._to_pin(self.clip(np.asarray(posture, dtype=float).reshape(-1)))
        model, data, fid = self.model, self.data, self.frame_id
        priority, floor_m = self.position_priority, 0.01 * tol_pos
        if self._weighted:
            look = partial(self._look_weighted, p_t=p_t, R_t=R_t, floor_m=floor_m)
            direction = partial(self._weighted_step, rest=rest, posture_gain=posture_gain)
        else:
            look = partial(self._look, p_t=p_t, R_t=R_t)
            direction = partial(self._dls_step, rest=rest, posture_gain=posture_gain)
        qp = self._to_pin(seed)
        e, err, pos_err, rot_err, M = look(qp)
        J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        lam = max(damping, _MIN_DAMPING)
        done = 0
        gain = math.inf  # the rotation error the last kept step removed (position priority)

        def converged() -> bool:
            if priority:
                return pos_err < floor_m and (rot_err < tol_rot or gain < 0.01 * tol_rot)
            return pos_err < tol_pos and rot_err < tol_rot

        while done < iterations and not converged():
            step = direction(J, e, M, lam, qp)
            candidate = np.minimum(np.maximum(qp + step, lo), hi)
            e_c, err_c, pe_c, re_c, M_c = look(candidate)
            if priority:
                candidate, (e_c, err_c, pe_c, re_c, M_c) = self._position_corrected(
                    candidate, (e_c, err_c, pe_c, re_c, M_c), look, max(damping, _MIN_DAMPING), floor_m)
            done += 1
            if err_c < err:
                gain = rot_err - re_c
                qp, e, err, pos_err, rot_err, M = candidate, e_c, err_c, pe_c, re_c, M_c
                J = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                lam = max(lam * 0.5, _MIN_DAMPING)
            else:
                lam = min(lam * 4.0, _MAX_DAMPING)
        ok = bool(
            np.isfinite(pos_err)
            and pos_err <= max(tol_pos, self.success_position_m)
            and (priority or rot_err <= max(tol_rot, self.success_rotation_rad))
        )
        return IKResult(q=self._from_pin(qp), success=ok, position_error_m=pos_err,
                        rotation_error_rad=rot_err, iterations=done,
                        reached_pose=np.concatenate((M.translation, mat_to_quat(M.rotation))))


#: Weight of rotation (rad) against translation (m) when the solver compares errors: 1 mrad ~ 0.1 mm.
_ROTATION_WEIGHT = 0.1
_MIN_DAMPING, _MAX_DAMPING = 1e-3, 1.0


def limit_blas_threads() -> None:
    """Limit every BLAS library loaded so far to one thread (``ROBOICL_BLAS_THREADS`` overrides).

    The IK's algebra is 6x6; OpenBLAS waking a second thread for it costs far more than the
    arithmetic when the cores are busy with physics and rendering (1.9 ms for a 6x6 inverse inside
    episodes against 3 µs on one thread, as measured). Limiting around each solve instead (and
    restoring) makes OpenBLAS resize its pool every call, 20-50 µs, so each chain applies the limit
    when it is built, which also catches libraries loaded since (robosuite brings scipy's): a
    process that builds IK chains is a control process.
    """
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(os.environ.get("ROBOICL_BLAS_THREADS", "1")), user_api="blas")
    except Exception:  # pragma: no cover - threadpoolctl is a dependency; run unlimited without it
        pass


def _mj_body_path(model: Any, root_id: int, tip_id: int, root_body: str, tip_body: str) -> list[int]:
    """Body ids from ``root_id`` down to ``tip_id``."""
    path = [tip_id]
    while path[-1] != root_id:
        parent = int(model.body_parentid[path[-1]])
        if path[-1] == 0:
            raise ValueError(
                f"tip body {tip_body!r} is not below root body {root_body!r}; pick the arm's base "
                "body as root_body and a body of the same arm as tip_body"
            )
        path.append(parent)
    path.reverse()  # root ... tip
    return path


def _mj_static_base(model: Any, root_id: int) -> Any:
    """The root body's parent frame in the world: bodies above the root are static, composed at qpos0."""
    base = pin.SE3.Identity()
    above = []
    b = int(model.body_parentid[root_id])
    while b != 0:
        above.append(b)
        b = int(model.body_parentid[b])
    for b in reversed(above):
        base = base * _se3(model.body_quat[b], model.body_pos[b])
    return base


def _mj_chain_joints(model: Any, path: Sequence[int], joint_names: Sequence[str] | None,
                     root_body: str, tip_body: str) -> list[str]:
    """The IK joints: ``joint_names`` checked against the path, or every hinge and slide on it."""
    chain_joints: list[int] = []
    for b in path:
        adr, num = int(model.body_jntadr[b]), int(model.body_jntnum[b])
        chain_joints.extend(range(adr, adr + num))
    names_on_path = [model.joint(j).name for j in chain_joints]
    if joint_names is None:
        selected = [j for j in chain_joints if int(model.jnt_type[j]) in (_MJ_HINGE, _MJ_SLIDE)]
        names = [model.joint(j).name for j in selected]
    else:
        names = list(joint_names)
        unknown = [n for n in names if n not in names_on_path]
        if unknown:
            raise ValueError(
                f"joints {unknown} are not on the path {root_body!r} -> {tip_body!r}; "
                f"the joints there are {names_on_path}"
            )
    if not names:
        raise ValueError(f"no hinge or slide joint between {root_body!r} and {tip_body!r}")
    return names


def _mj_pin_joint(model: Any, j: int, name: str) -> Any:
    """Pinocchio's model of MuJoCo joint ``j`` (a hinge or a slide about its own axis)."""
    jtype = int(model.jnt_type[j])
    axis = np.asarray(model.jnt_axis[j], dtype=float)
    if jtype == _MJ_HINGE:
        return pin.JointModelRevoluteUnaligned(axis)
    if jtype == _MJ_SLIDE:
        return pin.JointModelPrismaticUnaligned(axis)
    raise ValueError(
        f"joint {name!r} is a free or ball joint; only hinge and slide joints can be "
        "IK joints (leave it out of joint_names)"
    )

def _mj_body_id(model: Any, name: str) -> int:
    try:
        return int(model.body(name).id)
    except KeyError:
        names = [model.body(i).name for i in range(model.nbody)]
        raise ValueError(f"body {name!r} is not in the MuJoCo model; bodies are {names}") from None


__all__ = [
    "DEFAULT_SUCCESS_POSITION_M", "DEFAULT_SUCCESS_ROTATION_RAD", "MAX_ITERATIONS", "KinematicChain",
    "limit_blas_threads",
]
