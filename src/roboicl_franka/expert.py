"""Scripted privileged experts for the Franka tasks (demonstrations and ``model=scripted``).

Each expert is a small phase machine over simulator state. Every ``plan(horizon)`` call reads the
current state, advances past phases whose goal is met, and returns rows that walk the grip point from
its *observed* pose towards the current phase's goal in bounded steps — the same accumulation the
executor applies — so a plan executed only in part, or interrupted, is simply replanned next call.
Phase progress is measured on the robot and the objects, never on how many rows were planned.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from roboicl_core.geometry import (
    accumulate_pose,
    bounded_delta,
    mat_to_quat,
    orientation_error,
    quat_from_rotvec,
    quat_mul,
    quat_to_mat,
    rotvec_between,
    wrap_angle,
)

from . import stages as st

OPEN, CLOSED = 1.0, 0.0

FAST_M = 0.015
"""Per-step translation in free space (0.375 m/s at 25 Hz), capped at the embodiment's bound."""
SLOW_M = 0.008
"""Per-step translation near contact (grasping, placing)."""
TURN_RAD = 0.05
"""Per-step rotation, capped at the embodiment's published rotation bound."""
BOUND_MARGIN = 0.9
"""Fraction of the published per-step bounds the expert plans at most."""
MAX_JOINT_STEP_RAD = 0.05
"""Per-step joint motion the expert plans at most (the tracking lag adds about as much again)."""
GRASP_STEPS = 8
RELEASE_STEPS = 6
MAX_RESTARTS = 3


# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------


def down_quat(yaw: float) -> np.ndarray:
    """Gripper pointing straight down with its finger-closing axis at ``yaw`` in the table plane."""
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    return mat_to_quat(R)


def finger_yaw(quat: np.ndarray) -> float:
    R = quat_to_mat(quat)
    return math.atan2(R[1, 0], R[0, 0])


def nearest_yaw(base: float, period: float, current: float) -> float:
    """The angle ``base + k·period`` closest to ``current``."""
    k = round((current - base) / period)
    return base + k * period


def body_yaw(quat_wxyz: np.ndarray) -> float:
    R = quat_to_mat(quat_wxyz)
    return math.atan2(R[1, 0], R[0, 0])


def rotate_pose_about(pose: np.ndarray, point: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``pose`` rigidly rotated by ``angle`` about the line through ``point`` along ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    dq = quat_from_rotvec(axis * angle)
    R = quat_to_mat(dq)
    p = np.asarray(point, float) + R @ (np.asarray(pose[:3], float) - point)
    q = quat_mul(dq, pose[3:])
    return np.r_[p, q / np.linalg.norm(q)]


def step_rows(start: np.ndarray, goal: np.ndarray, gripper: float, horizon: int,
              max_m: float, max_rad: float, joints: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
              q_start: np.ndarray | None = None, max_joint_rad: float = 0.0) -> np.ndarray:
    """``horizon`` rows moving ``start`` to ``goal`` in straight, bounded steps, then holding.

    With ``joints(pose, q_seed) -> q`` (an IK) a row whose joint motion exceeds ``max_joint_rad`` is
    shortened: near a stretched-out arm a centimetre can cost a large joint step, and the executor's
    continuity guard refuses joint targets that lead the observed joints by more than 0.15 rad.
    """
    rows = np.zeros((horizon, 7))
    pose = np.array(start, dtype=float)
    q = None if q_start is None else np.asarray(q_start, float)
    for k in range(horizon):
        step, _ = bounded_delta(pose, goal, max_m, max_rad)
        d, r = step[:3], step[3:]
        nxt = accumulate_pose(pose, step)
        if joints is not None and q is not None and max_joint_rad > 0:
            q_next = joints(nxt, q)
            dq = float(np.max(np.abs(q_next - q)))
            if dq > max_joint_rad:
                scale = max_joint_rad / dq
                d, r = d * scale, r * scale
                nxt = accumulate_pose(pose, np.r_[d, r])
                q_next = joints(nxt, q)
            q = q_next
        rows[k, :3], rows[k, 3:6], rows[k, 6] = d, r, gripper
        pose = nxt
    return rows


# --------------------------------------------------------------------------------------------------
# Phase machine
# --------------------------------------------------------------------------------------------------


@dataclass
class Phase:
    name: str
    goal: Callable[[ScriptedExpert], tuple[np.ndarray, float]]
    """(target pose7, gripper) from the current simulator state."""
    done: Callable[[ScriptedExpert], bool]
    speed_m: float = FAST_M
    on_enter: Callable[[ScriptedExpert], None] | None = None


class ScriptedExpert:
    """Runs a list of phases against one ``FrankaEmbodiment``; ``plan`` never executes anything."""

    def __init__(self, embodiment: Any, phases: list[Phase],
                 lost: Callable[[ScriptedExpert], bool] | None = None) -> None:
        self.emb = embodiment
        self._scene = embodiment.env  # the phase functions hold references into this scene
        self.phases = phases
        self.lost = lost
        """Returns True when the object slipped out of the gripper: start over from phase 0."""
        self.reset()

    # state the phase functions read -------------------------------------------------------------

    @property
    def env(self) -> Any:
        return self.emb.env

    @property
    def pose(self) -> np.ndarray:
        return self.emb.ee_pose()

    @property
    def steps_in_phase(self) -> int:
        return self.emb.step - self.phase_start

    def reached(self, goal: np.ndarray, tol_m: float = 0.006, tol_rad: float = 0.05) -> bool:
        p = self.pose
        return bool(np.linalg.norm(p[:3] - goal[:3]) < tol_m and orientation_error(p[3:], goal[3:]) < tol_rad)

    def at_goal(self, tol_m: float = 0.006, tol_rad: float = 0.05) -> bool:
        return self.reached(self.phases[self.index].goal(self)[0], tol_m, tol_rad)

    # contract ------------------------------------------------------------------------------------

    def reset(self) -> None:
        self.index = 0
        self.phase_start = self.emb.step
        self.memo: dict[str, Any] = {}
        self.restarts = 0
        self._enter(0)

    @property
    def note(self) -> str:
        return f"scripted expert: {self.phases[self.index].name}"

    def _enter(self, index: int) -> None:
        self.index = index
        self.phase_start = self.emb.step
        hook = self.phases[index].on_enter
        if hook is not None:
            hook(self)

    def _advance(self) -> None:
        if self.index > 0 and self.lost is not None and self.lost(self) and self.restarts < MAX_RESTARTS:
            self.restarts += 1
            self.memo = {}
            self._enter(0)
        for _ in range(len(self.phases)):
            if self.index + 1 < len(self.phases) and self.phases[self.index].done(self):
                self._enter(self.index + 1)
            else:
                break

    def plan(self, horizon: int) -> np.ndarray:
        if self.emb.env is not self._scene:
            raise RuntimeError("the franka scene was rebuilt since this expert was made; call "
                               "embodiment.expert() again after reset()")
        self._advance()
        phase = self.phases[self.index]
        goal, gripper = phase.goal(self)
        chain = self.emb.chain
        # The published bounds are the executable ones: plan a little inside them, so the
        # increments between recorded targets (which also carry the arm's sub-millimetre lag
        # corrections) stay inside the bounds TRAIN windows are validated against.
        spec = self.emb.spec
        return step_rows(
            self.pose, goal, gripper, int(horizon), min(phase.speed_m, BOUND_MARGIN * spec.max_translation_m),
            min(TURN_RAD, BOUND_MARGIN * spec.max_rotation_rad),
            joints=lambda pose, q: chain.solve(pose, q, iterations=3).q,
            q_start=self.emb.joint_state()["arm"], max_joint_rad=MAX_JOINT_STEP_RAD,
        )


def _hold_here(e: ScriptedExpert, key: str) -> np.ndarray:
    """The pose at phase entry (kept in memo), for phases that stay still while the gripper moves."""
    return e.memo.setdefault(key, e.pose.copy())


def _waited(n: int) -> Callable[[ScriptedExpert], bool]:
    return lambda e: e.steps_in_phase >= n


def _reached(tol_m: float = 0.006, tol_rad: float = 0.05) -> Callable[[ScriptedExpert], bool]:
    return lambda e: e.at_goal(tol_m, tol_rad)


def _remember_pose(key: str) -> Callable[[ScriptedExpert], None]:
    def hook(e: ScriptedExpert) -> None:
        e.memo[key] = e.pose.copy()

    return hook


def _pose_at(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    return np.r_[np.asarray(pos, float), quat]


# --------------------------------------------------------------------------------------------------
# Shared pick phases
# --------------------------------------------------------------------------------------------------


def pick_phases(object_pos: Callable[[ScriptedExpert], np.ndarray],
                grasp_yaw: Callable[[ScriptedExpert], float],
                above_m: float = 0.08, grasp_dz: float = 0.0, lift_to_z: float | None = None,
                lift_m: float = 0.12) -> list[Phase]:
    """Approach above the object, descend, close, lift (to ``lift_to_z`` or by ``lift_m``)."""

    def grasp_quat(e: ScriptedExpert) -> np.ndarray:
        # Fix the yaw once per approach so the target does not chase the object's own wobble.
        if "yaw" not in e.memo:
            e.memo["yaw"] = grasp_yaw(e)
        return down_quat(e.memo["yaw"])

    def above(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        p = object_pos(e)
        return _pose_at(p + [0.0, 0.0, above_m + grasp_dz], grasp_quat(e)), OPEN

    def descend(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return _pose_at(object_pos(e) + [0.0, 0.0, grasp_dz], grasp_quat(e)), OPEN

    def close(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return _hold_here(e, "grasp_pose"), CLOSED

    def lift(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        start = e.memo["grasp_pose"]
        z = lift_to_z if lift_to_z is not None else start[2] + lift_m
        return np.r_[start[:2], max(z, start[2]), start[3:]], CLOSED

    def forget_grasp(e: ScriptedExpert) -> None:
        e.memo.pop("yaw", None)
        e.memo.pop("grasp_pose", None)

    return [
        Phase("move above the object", above, _reached(0.012, 0.06), FAST_M, on_enter=forget_grasp),
        Phase("descend to grasp height", descend, _reached(0.005, 0.05), SLOW_M),
        Phase("close the gripper", close, _waited(GRASP_STEPS), SLOW_M, on_enter=_remember_pose("grasp_pose")),
        Phase("lift the object", lift, _reached(0.01, 0.08), FAST_M),
    ]


def _yaw_for(e: ScriptedExpert, base: float, period: float) -> float:
    return nearest_yaw(base, period, finger_yaw(e.pose[3:]))


# --------------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------------


def _body(env: Any, body_id: int) -> tuple[np.ndarray, np.ndarray]:
    return np.array(env.sim.data.body_xpos[body_id]), np.array(env.sim.data.body_xquat[body_id])


def lift_expert(emb: Any) -> ScriptedExpert:
    def cube(e: ScriptedExpert) -> np.ndarray:
        return _body(e.env, e.env.cube_body_id)[0]

    def yaw(e: ScriptedExpert) -> float:
        return _yaw_for(e, body_yaw(_body(e.env, e.env.cube_body_id)[1]), math.pi / 2)

    phases = pick_phases(cube, yaw, lift_m=0.15)

    def lost(e: ScriptedExpert) -> bool:
        return e.index >= 3 and not st._grasping(e.env, e.env.cube) and e.steps_in_phase > 3

    return ScriptedExpert(emb, phases, lost)


def _carry_phases(held_pos: Callable[[ScriptedExpert], np.ndarray],
                  place_pos: Callable[[ScriptedExpert], np.ndarray],
                  carry_z: Callable[[ScriptedExpert], float],
                  release_z: float, retreat_m: float = 0.1, lower_m: float = SLOW_M,
                  align_tol: float = 0.006,
                  carry_quat: Callable[[ScriptedExpert], np.ndarray] | None = None) -> list[Phase]:
    """Carry a held object at ``carry_z`` over ``place_pos``, lower it to ``release_z`` above it, let go.

    The gripper keeps its grasp orientation unless ``carry_quat`` gives another one.
    """

    def hold_q(e: ScriptedExpert) -> np.ndarray:
        return carry_quat(e) if carry_quat is not None else e.memo["grasp_pose"][3:]

    def offset(e: ScriptedExpert) -> np.ndarray:
        # Grip point minus object position, measured live (the object hangs where the fingers hold
        # it), turned by the rotation the gripper still has to make: the offset it will have there.
        live = e.pose[:3] - held_pos(e)
        remaining = rotvec_between(hold_q(e), e.pose[3:])
        return quat_to_mat(quat_from_rotvec(remaining)) @ live

    def carry(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        target = place_pos(e) + offset(e)
        return np.r_[target[:2], carry_z(e) + offset(e)[2], hold_q(e)], CLOSED

    def carried(e: ScriptedExpert) -> bool:
        target = place_pos(e)
        return bool(np.linalg.norm(held_pos(e)[:2] - target[:2]) < align_tol and e.at_goal(0.012, 0.08))

    def lower(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        target = place_pos(e) + offset(e)
        return np.r_[target[:2], place_pos(e)[2] + release_z + offset(e)[2], hold_q(e)], CLOSED

    def lowered(e: ScriptedExpert) -> bool:
        # At height, or stalled on contact for a few steps (the object is resting on something).
        z = held_pos(e)[2]
        goal_z = place_pos(e)[2] + release_z
        hist = e.memo.setdefault("lower_z", {})
        hist[e.emb.step] = float(e.pose[2])
        earlier = [zz for s, zz in hist.items() if s <= e.emb.step - 6]
        stalled = bool(earlier) and abs(hist[e.emb.step] - earlier[-1]) < 0.002
        return bool(z < goal_z + 0.004 or stalled)

    def release(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return _hold_here(e, "release_pose"), OPEN

    def retreat(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        p = e.memo["release_pose"]
        return np.r_[p[:2], p[2] + retreat_m, p[3:]], OPEN

    def clear_lower(e: ScriptedExpert) -> None:
        e.memo.pop("lower_z", None)

    return [
        Phase("carry the object over the goal", carry, carried, FAST_M),
        Phase("lower the object", lower, lowered, lower_m, on_enter=clear_lower),
        Phase("open the gripper", release, _waited(RELEASE_STEPS), SLOW_M,
              on_enter=_remember_pose("release_pose")),
        Phase("move the gripper away", retreat, lambda e: False, FAST_M),
    ]


def stack_expert(emb: Any) -> ScriptedExpert:
    def cube_a(e: ScriptedExpert) -> np.ndarray:
        return _body(e.env, e.env.cubeA_body_id)[0]

    def cube_b(e: ScriptedExpert) -> np.ndarray:
        return _body(e.env, e.env.cubeB_body_id)[0]

    def yaw(e: ScriptedExpert) -> float:
        return _yaw_for(e, body_yaw(_body(e.env, e.env.cubeA_body_id)[1]), math.pi / 2)

    half_a = float(np.max(emb.env.cubeA.size)) if hasattr(emb.env.cubeA, "size") else 0.02
    half_b = float(np.max(emb.env.cubeB.size)) if hasattr(emb.env.cubeB, "size") else 0.025
    phases = pick_phases(cube_a, yaw, lift_m=0.1)
    phases += _carry_phases(
        cube_a, cube_b, lambda e: cube_b(e)[2] + half_b + half_a + 0.05,
        release_z=half_a + half_b + 0.004, retreat_m=0.08,
    )

    def lost(e: ScriptedExpert) -> bool:
        return 3 <= e.index <= 4 and not st._grasping(e.env, e.env.cubeA) and e.steps_in_phase > 3

    return ScriptedExpert(emb, phases, lost)


def pick_place_can_expert(emb: Any) -> ScriptedExpert:
    env = emb.env
    can_id = env.obj_body_id[st.can_object(env).name]

    def can(e: ScriptedExpert) -> np.ndarray:
        return _body(e.env, can_id)[0]

    bin_lo = np.asarray(env.bin1_pos[:2]) - np.asarray(env.bin_size[:2]) / 2.0
    bin_hi = np.asarray(env.bin1_pos[:2]) + np.asarray(env.bin_size[:2]) / 2.0

    def yaw(e: ScriptedExpert) -> float:
        # A standing cylinder takes any yaw, but the hand is 20 cm long along the finger axis: lay
        # that axis along the direction with the most room to the bin walls.
        p = can(e)[:2]
        room = np.minimum(p - bin_lo, bin_hi - p)
        base = 0.0 if room[0] >= room[1] else math.pi / 2
        return _yaw_for(e, base, math.pi)

    base = np.array(env.sim.data.body_xpos[env.sim.model.body_name2id("robot0_base")])
    centre = st.can_target(env)
    half = np.array([env.bin_size[0], env.bin_size[1]]) / 4.0
    margin = 0.045  # the can's radius plus clearance from the compartment walls
    # The compartment's far corner is out of a top-down Panda's reach: aim for its nearest point.
    place_xy = np.clip(base[:2], centre[:2] - half + margin, centre[:2] + half - margin)
    outward = np.r_[place_xy - base[:2], 0.0]
    outward /= np.linalg.norm(outward)
    tilt_axis = np.cross([0.0, 0.0, -1.0], outward)

    def target(e: ScriptedExpert) -> np.ndarray:
        return np.r_[place_xy, centre[2]]

    def tilted(e: ScriptedExpert) -> np.ndarray:
        # Pitch the gripper 25 degrees outwards so the wrist stays inside the arm's reach.
        q = quat_mul(quat_from_rotvec(tilt_axis * math.radians(25.0)), e.memo["grasp_pose"][3:])
        return q / np.linalg.norm(q)

    carry_z = float(env.bin2_pos[2]) + 0.22
    # Grip 2 cm above the can's centre: lower, the hand itself lands on the can's lid.
    phases = pick_phases(can, yaw, grasp_dz=0.02, lift_to_z=carry_z)
    phases += _carry_phases(can, target, lambda e: carry_z, release_z=0.09, retreat_m=0.12,
                            align_tol=0.015, carry_quat=tilted)

    def lost(e: ScriptedExpert) -> bool:
        return 3 <= e.index <= 4 and not st._grasping(e.env, st.can_object(e.env)) and e.steps_in_phase > 3

    return ScriptedExpert(emb, phases, lost)


def nut_assembly_square_expert(emb: Any) -> ScriptedExpert:
    env = emb.env
    nut = st.square_nut(env)
    nut_id = env.obj_body_id[nut.name]
    handle_site = env.sim.model.site_name2id(nut.important_sites["handle"])

    def handle(e: ScriptedExpert) -> np.ndarray:
        return np.array(e.env.sim.data.site_xpos[handle_site])

    def nut_center(e: ScriptedExpert) -> np.ndarray:
        return _body(e.env, nut_id)[0]

    def yaw(e: ScriptedExpert) -> float:
        # Fingers close across the handle: along the nut's own y axis.
        return _yaw_for(e, body_yaw(_body(e.env, nut_id)[1]) + math.pi / 2, math.pi)

    def peg(e: ScriptedExpert) -> np.ndarray:
        return np.array(e.env.sim.data.body_xpos[e.env.peg1_body_id])

    table_z = float(env.model.mujoco_arena.table_offset[2])
    base_xy = np.array(env.sim.data.body_xpos[env.sim.model.body_name2id("robot0_base")][:2])
    chain = emb.chain

    def carry_q(e: ScriptedExpert) -> np.ndarray:
        # The peg is near the edge of a top-down Panda's reach: turn the nut so that its handle (and
        # the gripper holding it) ends up on the robot's side of the peg, as far as the wrist allows.
        if "carry_q" not in e.memo:
            grasp_q = e.memo["grasp_pose"][3:]
            off = e.pose[:3] - nut_center(e)
            toward = base_xy - peg(e)[:2]
            now = math.atan2(off[1], off[0])
            want = math.atan2(toward[1], toward[0])
            q = e.emb.joint_state()["arm"]
            best = None
            for deviation in (0.0, 0.5, -0.5, 1.0, -1.0, 1.5, -1.5):
                base_turn = float(wrap_angle(want + deviation - now))
                for turn in (base_turn, base_turn - 2 * math.pi, base_turn + 2 * math.pi):
                    quat = _yawed(grasp_q, turn)
                    Rz = quat_to_mat(quat_from_rotvec([0.0, 0.0, turn]))
                    pos = np.r_[peg(e)[:2], table_z + 0.21] + Rz @ off
                    sol = chain.solve(np.r_[pos, quat], q, iterations=60)
                    margin = min(sol.q[6] - chain.lower[6], chain.upper[6] - sol.q[6])
                    if sol.success and margin > 0.15:
                        cost = abs(deviation) + 0.3 * abs(turn)
                        if best is None or cost < best[0]:
                            best = (cost, quat)
                if best is not None:
                    break
            e.memo["carry_q"] = best[1] if best is not None else grasp_q
        return e.memo["carry_q"]

    # The peg top is 0.1 m above its body origin; carry the nut clear of it.
    phases = pick_phases(handle, yaw, lift_to_z=table_z + 0.21)
    phases += _carry_phases(
        nut_center,
        lambda e: np.r_[peg(e)[:2], table_z],
        lambda e: table_z + 0.21,
        release_z=0.015,
        retreat_m=0.1,
        lower_m=0.006,
        align_tol=0.003,
        carry_quat=carry_q,
    )

    def lost(e: ScriptedExpert) -> bool:
        return 3 <= e.index <= 4 and not st._grasping(e.env, st.square_nut(e.env)) and e.steps_in_phase > 3

    return ScriptedExpert(emb, phases, lost)


def facing_quats(forward: np.ndarray) -> list[np.ndarray]:
    """The two gripper orientations pointing along horizontal ``forward``, fingers closing vertically."""
    z = np.asarray(forward, float) / np.linalg.norm(forward)
    out = []
    for sign in (1.0, -1.0):
        x = np.array([0.0, 0.0, sign])
        out.append(mat_to_quat(np.column_stack([x, np.cross(z, x), z])))
    return out


def door_expert(emb: Any) -> ScriptedExpert:
    env = emb.env
    model, data = env.sim.model, env.sim.data
    hinge_j = model.joint_name2id(env.door.joints[0])
    latch_j = model.joint_name2id(env.door.joints[1]) if env.use_latch else None
    door_body = env.object_body_ids["door"]
    latch_body = env.object_body_ids["latch"]
    turn_to = 1.35  # rad; the latch lets go beyond about 1.2
    chain = emb.chain

    def handle(e: ScriptedExpert) -> np.ndarray:
        return np.array(data.site_xpos[env.door_handle_site_id])

    def into_door(e: ScriptedExpert) -> np.ndarray:
        # The latch turns about the door's normal, pointing from the handle side into the panel.
        n = np.array(data.xaxis[latch_j]) if latch_j is not None else -np.array(data.xmat[door_body]).reshape(3, 3)[:, 1]
        n[2] = 0.0
        return n / np.linalg.norm(n)

    def grasp_quat(e: ScriptedExpert) -> np.ndarray:
        # The Panda hand is 20 cm wide along its finger axis and the lever stands 10 cm off the
        # panel, so the gripper comes in horizontally with the fingers closing over and under it
        # (of the two symmetric grasps, the one nearer the current orientation).
        if "grasp_q" not in e.memo:
            options = facing_quats(into_door(e))
            e.memo["grasp_q"] = min(options, key=lambda q: orientation_error(q, e.pose[3:]))
        return e.memo["grasp_q"]

    def front(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return np.r_[handle(e) - 0.09 * into_door(e), grasp_quat(e)], OPEN

    def around(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return np.r_[handle(e) + 0.005 * into_door(e), grasp_quat(e)], OPEN

    def close(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        return _hold_here(e, "grasp_pose"), CLOSED

    def relative(e: ScriptedExpert, body: int, key: str) -> tuple[np.ndarray, np.ndarray]:
        """The grasp pose in ``body``'s frame, fixed at the first call of a phase."""
        if key not in e.memo:
            R = np.array(data.xmat[body]).reshape(3, 3)
            p = e.pose
            e.memo[key] = (R.T @ (p[:3] - data.xpos[body]), quat_mul(_conj(mat_to_quat(R)), p[3:]))
        return e.memo[key]

    def attached(body: int, rel: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        rel_p, rel_q = rel
        R = np.array(data.xmat[body]).reshape(3, 3)
        return np.r_[data.xpos[body] + R @ rel_p, quat_mul(mat_to_quat(R), rel_q)]

    def turn_sign(e: ScriptedExpert) -> float:
        # The latch lets go whichever way the lever turns; turn it the way the wrist has room for.
        if "turn_sign" not in e.memo:
            anchor, axis = np.array(data.xanchor[latch_j]), np.array(data.xaxis[latch_j])
            q = e.emb.joint_state()["arm"]
            scores = {
                sign: _path_margin(chain, q, [rotate_pose_about(e.pose, anchor, axis, sign * a)
                                              for a in np.linspace(0.1, turn_to, 14)])
                for sign in (1.0, -1.0)
            }
            e.memo["turn_sign"] = max(scores, key=lambda k: scores[k])
        return e.memo["turn_sign"]

    def turn(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        sign = turn_sign(e)
        now = attached(latch_body, relative(e, latch_body, "on_latch"))
        angle = sign * float(data.qpos[model.jnt_qposadr[latch_j]])
        ahead = sign * (min(turn_to, angle + 0.3) - angle)
        goal = rotate_pose_about(now, np.array(data.xanchor[latch_j]), np.array(data.xaxis[latch_j]), ahead)
        return goal, CLOSED

    def turned(e: ScriptedExpert) -> bool:
        return abs(float(data.qpos[model.jnt_qposadr[latch_j]])) > turn_to - 0.07

    def pull(e: ScriptedExpert) -> tuple[np.ndarray, float]:
        now = attached(door_body, relative(e, door_body, "on_door"))
        angle = float(data.qpos[model.jnt_qposadr[hinge_j]])
        ahead = min(0.38, angle + 0.12) - angle
        goal = rotate_pose_about(now, np.array(data.xanchor[hinge_j]), np.array(data.xaxis[hinge_j]), ahead)
        return goal, CLOSED

    phases = [
        Phase("move in front of the handle", front, _reached(0.01, 0.06), FAST_M),
        Phase("reach around the handle", around, _reached(0.005, 0.05), SLOW_M),
        Phase("close the gripper on the handle", close, _waited(GRASP_STEPS), SLOW_M,
              on_enter=_remember_pose("grasp_pose")),
    ]
    if latch_j is not None:
        phases.append(Phase("push the handle down", turn, turned, SLOW_M))
    phases.append(Phase("pull the door open", pull, lambda e: False, SLOW_M))

    def lost(e: ScriptedExpert) -> bool:
        touching = st._door(e.env, {})["handle_touched"]
        return e.index >= 3 and not touching and e.steps_in_phase > 5

    return ScriptedExpert(emb, phases, lost)


def _path_margin(chain: Any, q: np.ndarray, path: list[np.ndarray]) -> tuple[bool, float]:
    """Follow ``path`` with the per-step IK the executor uses: (every step solved, joint-limit margin)."""
    ok, margin = True, float("inf")
    for pose in path:
        sol = chain.solve(pose, q, iterations=5)
        ok = ok and sol.success
        q = sol.q
        margin = min(margin, float(np.min(q - chain.lower)), float(np.min(chain.upper - q)))
    return ok, margin


def _yawed(quat: np.ndarray, angle: float) -> np.ndarray:
    q = quat_mul(quat_from_rotvec([0.0, 0.0, angle]), quat)
    return q / np.linalg.norm(q)


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


EXPERTS: dict[str, Callable[[Any], ScriptedExpert]] = {
    "lift": lift_expert,
    "stack": stack_expert,
    "pick_place_can": pick_place_can_expert,
    "nut_assembly_square": nut_assembly_square_expert,
    "door": door_expert,
}


def make_expert(task: str, embodiment: Any) -> ScriptedExpert:
    if task not in EXPERTS:
        raise KeyError(f"no scripted expert for franka task {task!r}; experts: {', '.join(EXPERTS)}")
    return EXPERTS[task](embodiment)


__all__ = ["EXPERTS", "ScriptedExpert", "make_expert"]
