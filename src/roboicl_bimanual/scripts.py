"""Waypoint scripts of the scripted expert, one per task, built from a few skills.

Skills: ``pick`` (top-down grasp and lift), ``place`` (carry a held object to a destination, lower,
release, back off), ``right_presents`` + ``left_takes`` (a handover of a long object lying along x:
the right arm holds it up by its +x end, the left arm grasps its -x end, the right lets go),
``into_bin`` and ``park``. Every grasp is top-down: a ViperX gripper turning from pointing down to
pointing sideways passes the wrist singularity (wrist_angle = 0), where the IK's joint steps jump
past the continuity guard. Goals are functions of the privileged world, evaluated when a waypoint
begins (or at every call for ``track`` waypoints).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from roboicl_core.geometry import mat_to_quat, quat_to_mat, wrap_angle

from .suite import COVER_SLOTS_X, Layout
from .waypoints import (
    SLOW,
    Waypoint,
    carried_pose,
    grasp_yaw,
    link6_for_tip,
    natural_yaw,
    topdown_quat,
    with_z,
)
from .world import World

OPEN, CLOSED = 1.0, 0.0
#: Rows to wait for the fingers to close on an object (kp 200 finger actuators) and to open.
CLOSE_ROWS = 8
OPEN_ROWS = 6
#: Where the right arm holds an object up for the left arm to take: its centre (x, y), the height
#: of its bottom, and how far from its middle each hand grasps it (the grippers are 7 cm wide).
HANDOVER_XY = (0.0, 0.50)
HANDOVER_BOTTOM_Z = 0.16
HANDOVER_GRASP_OFFSET = 0.048


def gripper_yaw(quat: np.ndarray) -> float:
    """Yaw of a top-down gripper's finger axis."""
    R = quat_to_mat(quat)
    return math.atan2(R[1, 1], R[0, 1])


# --------------------------------------------------------------------------------------------------
# Skills
# --------------------------------------------------------------------------------------------------


def pick(arm: str, obj: str, *, tip_z: Callable[[World], float], period: float | None = math.pi / 2,
         axis_offset: float = 0.0, face_offset: float = 0.0, lift_z: float = 0.18,
         tag: str | None = None) -> list[Waypoint]:
    """Top-down grasp of ``obj`` with the fingertips at ``tip_z``, then lift link 6 to ``lift_z``.

    ``period`` is the symmetry of the object's faces (None: any yaw, a cylinder); ``face_offset``
    turns the finger axis relative to the object's x axis; ``axis_offset`` moves the grasp point
    along the object's x axis (grasp a peg off-centre).
    """
    tag = tag or f"{arm} picks {obj}"

    def quat(w: World) -> np.ndarray:
        p = w.pos(obj)
        if period is None:
            return topdown_quat(natural_yaw(arm, p))
        return topdown_quat(grasp_yaw(arm, p, w.yaw(obj) + face_offset, period))

    def point(w: World) -> np.ndarray:
        p = w.pos(obj)
        return p + axis_offset * w.mat(obj)[:, 0]

    def above(w, prev):
        p = point(w)
        top = w.bottom_z(obj) + w.objects[obj].rest_height + w.objects[obj].top_height
        return link6_for_tip([p[0], p[1], max(top + 0.05, tip_z(w) + 0.06)], quat(w))

    def down(w, prev):
        p = point(w)
        return link6_for_tip([p[0], p[1], tip_z(w)], quat(w))

    held = lambda w: w.holds(arm, obj)  # noqa: E731
    return [
        Waypoint(f"{tag}: move above it", {arm: above}, {arm: OPEN}),
        Waypoint(f"{tag}: descend", {arm: down}, {arm: OPEN}, speed=SLOW),
        Waypoint(f"{tag}: close the gripper", {arm: lambda w, prev: prev}, {arm: CLOSED},
                 settle=CLOSE_ROWS),
        Waypoint(f"{tag}: lift", {arm: lambda w, prev: with_z(prev, lift_z)}, {arm: CLOSED},
                 speed=SLOW, check=held, retry=f"{tag}: move above it"),
    ]


def place(arm: str, obj: str, dest: Callable[[World], np.ndarray], *, clearance: float = 0.05,
          quat: Callable[[World], np.ndarray] | None = None, drop: float = 0.004,
          retreat: float = 0.08, retry: str | None = None, tag: str | None = None) -> list[Waypoint]:
    """Carry the held ``obj`` so its centre reaches ``dest(world)`` (+``drop``), release, back off."""
    tag = tag or f"{arm} places {obj}"

    def target(w, height):
        q = None if quat is None else quat(w)
        return carried_pose(w, arm, obj, dest(w) + np.array([0.0, 0.0, height]), q)

    held = lambda w: w.holds(arm, obj)  # noqa: E731
    return [
        Waypoint(f"{tag}: carry it above the spot", {arm: lambda w, prev: target(w, clearance)},
                 {arm: CLOSED}, track=True, check=held, retry=retry),
        Waypoint(f"{tag}: lower it", {arm: lambda w, prev: target(w, drop)}, {arm: CLOSED},
                 speed=SLOW, track=True, check=held, retry=retry),
        Waypoint(f"{tag}: release", {arm: lambda w, prev: prev}, {arm: OPEN}, settle=OPEN_ROWS),
        Waypoint(f"{tag}: back off", {arm: lambda w, prev: with_z(prev, prev[2] + retreat)},
                 {arm: OPEN}, speed=SLOW),
    ]


def recovery(waypoints: list[Waypoint], unneeded: Callable[[World], bool]) -> list[Waypoint]:
    """``waypoints`` as a sequence the script passes over while ``unneeded`` holds (a retry target)."""
    first = waypoints[0]
    return [replace(first, skip_when=unneeded, skip=len(waypoints)), *waypoints[1:]]


def park(arm: str, home: np.ndarray, tag: str | None = None) -> Waypoint:
    return Waypoint(tag or f"{arm} returns home", {arm: lambda w, prev: home.copy()}, {arm: OPEN})


def aligned_topdown(arm: str, obj: str, face_yaw: Callable[[World], float], period: float):
    """Gripper orientation that turns the held ``obj`` so its faces line up with ``face_yaw``."""

    def quat(w: World) -> np.ndarray:
        g = gripper_yaw(w.ee_pose(arm)[3:])
        delta = float(wrap_angle(w.yaw(obj) - g))
        k = round((g - (face_yaw(w) - delta)) / period)
        return topdown_quat(float(wrap_angle(face_yaw(w) - delta + k * period)))

    return quat


def on_top_of(base: str, obj: str, gap: float = 0.003) -> Callable[[World], np.ndarray]:
    def dest(w: World) -> np.ndarray:
        p = w.pos(base)
        top = w.bottom_z(base) + 2 * w.objects[base].rest_height
        return np.array([p[0], p[1], top + w.objects[obj].rest_height + gap])

    return dest


def on_table_at(xy: Sequence[float], obj: str) -> Callable[[World], np.ndarray]:
    def dest(w: World) -> np.ndarray:
        return np.array([xy[0], xy[1], w.objects[obj].rest_height + 0.002])

    return dest


def zip_scripts(a: list[Waypoint], b: list[Waypoint]) -> list[Waypoint]:
    """Run two single-arm scripts side by side; each merged waypoint waits for both arms."""
    n = max(len(a), len(b))
    a = a + [None] * (n - len(a))
    b = b + [None] * (n - len(b))
    out = []
    for x, y in zip(a, b):
        parts = [p for p in (x, y) if p is not None]
        label = " | ".join(p.label for p in parts)
        checks = [p.check for p in parts if p.check is not None]
        out.append(Waypoint(
            label,
            {k: v for p in parts for k, v in p.poses.items()},
            {k: v for p in parts for k, v in p.grippers.items()},
            speed=min(p.speed for p in parts),
            turn=min(p.turn for p in parts),
            settle=max(p.settle for p in parts),
            track=any(p.track for p in parts),
            check=(lambda w, cs=tuple(checks): all(c(w) for c in cs)) if checks else None,
            retry=next((p.retry for p in parts if p.retry), None),
            aliases=tuple(name for p in parts for name in (p.label, *p.aliases)),
        ))
    return out


def block_tip_z(obj: str, above_bottom: float = 0.006) -> Callable[[World], float]:
    return lambda w: w.bottom_z(obj) + above_bottom


def top_tip_z(obj: str, below_top: float) -> Callable[[World], float]:
    return lambda w: w.bottom_z(obj) + 2 * w.objects[obj].rest_height - below_top


def home_of(w: World, arm: str) -> np.ndarray:
    return w.ee_pose(arm)


def arm_for(x: float) -> str:
    return "left" if x <= 0.0 else "right"


# --------------------------------------------------------------------------------------------------
# Handover of a long object lying along x: the right arm holds its +x end, the left arm its -x end
# --------------------------------------------------------------------------------------------------


def _end_offset(w: World, obj: str, sign: float) -> float:
    """Offset along the object's own x axis of the grasp point nearer world ``sign * x``."""
    return sign * HANDOVER_GRASP_OFFSET * (1.0 if w.mat(obj)[0, 0] > 0 else -1.0)


def right_presents(w0: World, obj: str) -> list[Waypoint]:
    """The right arm picks ``obj`` near its +x end and holds it level above the middle of the table."""
    grasp = pick("right", obj, tip_z=block_tip_z(obj, 0.005), axis_offset=_end_offset(w0, obj, +1),
                 lift_z=0.30, period=math.pi, face_offset=math.pi / 2)

    def middle(w: World, prev) -> np.ndarray:
        dest = np.array([HANDOVER_XY[0], HANDOVER_XY[1], HANDOVER_BOTTOM_Z + w.objects[obj].rest_height])
        q = aligned_topdown("right", obj, lambda w: 0.0, math.pi)(w)
        return carried_pose(w, "right", obj, dest, q)

    held = lambda w: w.holds("right", obj)  # noqa: E731
    return grasp + [
        Waypoint(f"right holds {obj} up in the middle", {"right": middle}, {"right": CLOSED},
                 track=True, settle=4, check=held, retry=grasp[0].label),
    ]


def left_takes(obj: str, home_right: np.ndarray) -> list[Waypoint]:
    """The left arm grasps the presented ``obj`` near its -x end; the right arm lets go and leaves."""
    tag = f"left takes {obj}"

    def point(w: World) -> np.ndarray:
        return w.pos(obj) + _end_offset(w, obj, -1) * w.mat(obj)[:, 0]

    def quat(w: World) -> np.ndarray:
        return topdown_quat(grasp_yaw("left", w.pos(obj), w.yaw(obj) + math.pi / 2, math.pi))

    def above(w, prev):
        p = point(w)
        return link6_for_tip([p[0], p[1], w.bottom_z(obj) + 2 * w.objects[obj].rest_height + 0.05], quat(w))

    def down(w, prev):
        p = point(w)
        return link6_for_tip([p[0], p[1], w.bottom_z(obj) + 0.004], quat(w))

    return [
        Waypoint(f"{tag}: move above its left end", {"left": above}, {"left": OPEN}, track=True),
        Waypoint(f"{tag}: descend", {"left": down}, {"left": OPEN}, speed=SLOW, track=True),
        Waypoint(f"{tag}: close the left gripper", {"left": lambda w, prev: prev}, {"left": CLOSED},
                 settle=CLOSE_ROWS),
        Waypoint(f"{tag}: open the right gripper", {"left": lambda w, prev: prev}, {"right": OPEN},
                 settle=OPEN_ROWS, check=lambda w: w.in_hand("left", obj),
                 retry=f"{tag}: move above its left end"),
        Waypoint(f"{tag}: right arm backs off",
                 {"right": lambda w, prev: with_z(prev, prev[2] + 0.08)}, {"right": OPEN}, speed=SLOW),
        Waypoint(f"{tag}: right arm returns home", {"right": lambda w, prev: home_right.copy()},
                 {"right": OPEN}),
    ]


def into_bin(arm: str, obj: str, spot: Sequence[float], retry: str | None = None) -> list[Waypoint]:
    """Carry the held ``obj`` level over ``spot`` in the bin, a little above the walls, and drop it."""

    def dest(w: World) -> np.ndarray:
        wall_top = w.pos("bin")[2] + 2 * w.objects["bin"].size[2]
        return np.array([spot[0], spot[1], wall_top + 0.02 + w.objects[obj].rest_height])

    return place(arm, obj, dest, clearance=0.03, drop=0.0, retreat=0.06, retry=retry,
                 quat=aligned_topdown(arm, obj, lambda w: 0.0, math.pi), tag=f"{arm} drops {obj} into the bin")


# --------------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------------


def script_pick(w: World, lay: Layout) -> list[Waypoint]:
    target = lay.params["target"]
    arm = arm_for(w.pos(target)[0])
    return pick(arm, target, tip_z=block_tip_z(target), lift_z=0.28)


def script_stack(w: World, lay: Layout) -> list[Waypoint]:
    top, base = lay.params["top"], lay.params["base"]
    arm = "left" if lay.params["side"] < 0 else "right"
    grasp = pick(arm, top, tip_z=block_tip_z(top), lift_z=0.22)
    return grasp + place(
        arm, top, on_top_of(base, top),
        quat=aligned_topdown(arm, top, lambda w: w.yaw(base), math.pi / 2),
        retry=grasp[0].label,
    )


def _free_spot(lay: Layout, side: int) -> tuple[float, float]:
    starts = [np.array(lay.poses[n][:2]) for n in ("red_block", "blue_block")]
    best, best_d = None, -1.0
    for x in np.linspace(0.06, 0.24, 7):
        for y in np.linspace(0.38, 0.64, 7):
            p = np.array([side * x, y])
            d = min(np.linalg.norm(p - s) for s in starts)
            if d > best_d:
                best, best_d = p, d
    return float(best[0]), float(best[1])


def script_swap(w: World, lay: Layout) -> list[Waypoint]:
    side = lay.params["side"]
    arm = "left" if side < 0 else "right"
    red0, blue0 = lay.poses["red_block"][:2], lay.poses["blue_block"][:2]
    spot = _free_spot(lay, side)
    out: list[Waypoint] = []
    for obj, dest, tag in (("red_block", spot, "red to a free spot"),
                           ("blue_block", red0, "blue to red's start"),
                           ("red_block", blue0, "red to blue's start")):
        grasp = pick(arm, obj, tip_z=block_tip_z(obj), lift_z=0.20, tag=f"{arm} picks {obj} ({tag})")
        out += grasp + place(arm, obj, on_table_at(dest, obj), retry=grasp[0].label,
                             tag=f"{arm} places {obj} ({tag})")
    return out


#: Fingertip height above a cup's top when grasping its knob (m): high enough that a policy a few
#: millimetres low still closes on the knob instead of pressing on the cup.
KNOB_GRASP_Z = 0.010


def _cup_moves(arm: str, cup: str, block: str) -> list[Waypoint]:
    knob_tip = lambda w: w.bottom_z(cup) + 2 * w.objects[cup].rest_height + KNOB_GRASP_Z  # noqa: E731
    grasp = pick(arm, cup, tip_z=knob_tip, period=None, lift_z=0.26, tag=f"{arm} picks {cup}")

    def over(w: World) -> np.ndarray:
        p = w.pos(block)
        return np.array([p[0], p[1], w.objects[cup].rest_height + 0.001])

    return grasp + place(arm, cup, over, clearance=0.06, drop=0.003, retry=grasp[0].label,
                         tag=f"{arm} covers {block} with {cup}")


def script_cover(w: World, lay: Layout) -> list[Waypoint]:
    order = lay.params["order"]
    home = {a: home_of(w, a) for a in ("left", "right")}
    first = zip_scripts(_cup_moves("left", "cup_0", order[0]), _cup_moves("right", "cup_2", order[2]))
    second = _cup_moves("left", "cup_1", order[1])
    slot = order.index(lay.params["named"])
    cup = f"cup_{slot}"
    arm = "right" if COVER_SLOTS_X[slot] > 0 else "left"
    other = "left" if arm == "right" else "right"
    knob_tip = lambda w: w.bottom_z(cup) + 2 * w.objects[cup].rest_height + KNOB_GRASP_Z  # noqa: E731
    reveal = pick(arm, cup, tip_z=knob_tip, period=None, lift_z=0.30, tag=f"{arm} lifts {cup}")
    return [*first, park("right", home["right"]), *second, park(other, home[other]), *reveal]


def script_peg(w: World, lay: Layout) -> list[Waypoint]:
    hx = w.objects["socket"].size[0]
    peg_half = w.objects["peg"].size[0]
    # Grasp the socket towards its left end and the peg towards its right end, so the free ends meet.
    socket_end = -0.015 if w.mat("socket")[0, 0] > 0 else 0.015
    peg_end = 0.015 if w.mat("peg")[0, 0] > 0 else -0.015
    grasp = zip_scripts(
        pick("left", "socket", tip_z=block_tip_z("socket", 0.006), period=math.pi, face_offset=math.pi / 2,
             axis_offset=socket_end, lift_z=0.24),
        pick("right", "peg", tip_z=block_tip_z("peg", 0.005), period=math.pi, face_offset=math.pi / 2,
             axis_offset=peg_end, lift_z=0.24),
    )
    meet_socket = np.array([-0.06, 0.50, 0.20])

    def socket_goal(w, prev):
        q = aligned_topdown("left", "socket", lambda w: 0.0, math.pi)(w)
        return carried_pose(w, "left", "socket", meet_socket, q)

    def mouth(w: World) -> tuple[np.ndarray, np.ndarray]:
        """The socket's mouth on the peg's side and the unit axis pointing into the bore."""
        R, c = w.mat("socket"), w.pos("socket")
        ax = R[:, 0] if R[0, 0] > 0 else -R[:, 0]
        return c + hx * ax, -ax

    def peg_goal(depth: float):
        def goal(w, prev):
            m, inward = mouth(w)
            Rp = w.mat("peg")
            lead = -Rp[:, 0] if Rp[0, 0] > 0 else Rp[:, 0]  # the peg's end pointing at the socket
            # Turn the right hand so the peg's axis lines up with the bore.
            axis = np.cross(lead, inward)
            s, c = np.linalg.norm(axis), float(np.dot(lead, inward))
            if s > 1e-9:
                k = axis / s
                K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                Rd = np.eye(3) + s * K + (1 - c) * K @ K
            else:
                Rd = np.eye(3)
            ee = w.ee_pose("right")
            q = mat_to_quat(Rd @ quat_to_mat(ee[3:]))
            centre = m + inward * (depth - peg_half)
            return carried_pose(w, "right", "peg", centre, q)

        return goal

    def peg_staging(w, prev):
        q = aligned_topdown("right", "peg", lambda w: 0.0, math.pi)(w)
        return carried_pose(w, "right", "peg", meet_socket + [hx + peg_half + 0.08, 0.0, 0.0], q)

    both = lambda w: w.holds("left", "socket") and w.holds("right", "peg")  # noqa: E731
    # A peg that jams against the mouth can slip out of the hand: it is picked again on its own
    # (the socket stays held), then brought back (a recovery the normal flow passes over).
    regrasp = recovery(pick("right", "peg", tip_z=block_tip_z("peg", 0.005), period=math.pi,
                            face_offset=math.pi / 2, axis_offset=peg_end, lift_z=0.24,
                            tag="right picks the peg again"),
                       lambda w: w.holds("right", "peg"))
    return [
        *grasp,
        *regrasp,
        # The socket goes first; the peg waits to its right so that it comes in along the bore.
        Waypoint("bring the socket to the middle, the peg beside it",
                 {"left": socket_goal, "right": peg_staging}, {"left": CLOSED, "right": CLOSED},
                 track=True, check=both, retry=grasp[0].label),
        Waypoint("hold the peg in front of the socket", {"right": peg_goal(-0.03)},
                 {"left": CLOSED, "right": CLOSED}, speed=SLOW, track=True, check=both,
                 retry=regrasp[0].label),
        Waypoint("line the peg up with the socket's mouth", {"right": peg_goal(-0.005)},
                 {"left": CLOSED, "right": CLOSED}, speed=SLOW / 2, track=True, settle=4, check=both,
                 retry=regrasp[0].label),
        Waypoint("push the peg into the socket", {"right": peg_goal(0.045)},
                 {"left": CLOSED, "right": CLOSED}, speed=SLOW / 2, track=True, settle=6, check=both,
                 retry=regrasp[0].label),
    ]


#: How far above its support a stacked block is released (m): pressed onto the block below, a block
#: lowered a few millimetres too far tips off it; dropped from 1 cm it lands flat.
STACK_DROP = 0.01


def script_tower(w: World, lay: Layout) -> list[Waypoint]:
    home = {a: home_of(w, a) for a in ("left", "right")}
    grasp_g = pick("left", "green_block", tip_z=block_tip_z("green_block", 0.005), lift_z=0.20)
    grasp_b = pick("right", "blue_block", tip_z=block_tip_z("blue_block", 0.005), lift_z=0.26)
    place_g = place("left", "green_block", on_top_of("red_block", "green_block"),
                    quat=aligned_topdown("left", "green_block", lambda w: w.yaw("red_block"), math.pi / 2),
                    drop=STACK_DROP, retry=grasp_g[0].label)
    # The blue pick runs beside the green one; if the block slips out while the right arm waits,
    # it is picked again on its own (a recovery the normal flow passes over).
    regrasp_b = recovery(pick("right", "blue_block", tip_z=block_tip_z("blue_block", 0.005), lift_z=0.26,
                              tag="right picks blue_block again"),
                         lambda w: w.holds("right", "blue_block"))
    place_b = place("right", "blue_block", on_top_of("green_block", "blue_block"),
                    quat=aligned_topdown("right", "blue_block", lambda w: w.yaw("green_block"), math.pi / 2),
                    drop=STACK_DROP, retry=regrasp_b[0].label)
    return [*zip_scripts(grasp_g, grasp_b), *place_g, park("left", home["left"]), *regrasp_b, *place_b,
            park("right", home["right"])]


def script_handover(w: World, lay: Layout) -> list[Waypoint]:
    home = {a: home_of(w, a) for a in ("left", "right")}
    o = "red_bar"
    return [*right_presents(w, o), *left_takes(o, home["right"]), *into_bin("left", o, w.pos("bin")[:2]),
            park("left", home["left"])]


def script_bottles(w: World, lay: Layout) -> list[Waypoint]:
    home = {a: home_of(w, a) for a in ("left", "right")}
    near, far = lay.params["near"], lay.params["far"]
    c = w.pos("bin")[:2]
    first_spot, second_spot = c + np.array([0.0, -0.04]), c + np.array([0.0, 0.04])
    left = pick("left", near, tip_z=block_tip_z(near, 0.005), period=math.pi, face_offset=math.pi / 2,
                lift_z=0.30)
    left += into_bin("left", near, first_spot, retry=left[0].label)
    both = zip_scripts(left, right_presents(w, far))
    return [*both, park("left", home["left"]), *left_takes(far, home["right"]),
            *into_bin("left", far, second_spot), park("left", home["left"])]


SCRIPTS: dict[str, Callable[[World, Layout], list[Waypoint]]] = {
    "pick_by_language": script_pick,
    "stack_by_language": script_stack,
    "swap_blocks": script_swap,
    "cover_blocks": script_cover,
    "insert_peg": script_peg,
    "build_tower": script_tower,
    "handover_to_bin": script_handover,
    "bottles_to_bin": script_bottles,
}
