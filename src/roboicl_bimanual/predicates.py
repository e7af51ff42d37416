"""Stage predicates of every task, in the order of the task's ``stages``.

Each predicate reads the privileged ``World`` and the episode's ``Layout`` and says whether its
stage holds *now*. The embodiment latches stages in order (a stage counts once it holds after the
previous one was reached); the score is the score of the highest stage reached, as in RoboDojo's
transition mode.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .suite import CUP_SIZE, Layout
from .world import TABLE_Z, World

Predicate = Callable[[World, Layout], bool]

#: An object is "on the table" when its bottom is this close to the table top.
REST_TOL = 0.006


def _xy_dist(a, b) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


def held(w: World, name: str) -> bool:
    return bool(w.holders(name))


def lifted(w: World, name: str, height: float) -> bool:
    return held(w, name) and w.bottom_z(name) >= TABLE_Z + height


def on_table(w: World, name: str) -> bool:
    return w.bottom_z(name) <= TABLE_Z + REST_TOL and w.touching(name, "table")


def resting_on(w: World, top: str, base: str, xy_tol: float) -> bool:
    """``top`` sits on ``base``: centred within ``xy_tol``, its bottom at ``base``'s top, touching."""
    gap = w.bottom_z(top) - (w.bottom_z(base) + 2 * w.objects[base].rest_height)
    return (
        abs(gap) < REST_TOL
        and _xy_dist(w.pos(top), w.pos(base)) < xy_tol
        and w.touching(top, base)
    )


def free(w: World, *names: str) -> bool:
    """No gripper touches any of ``names``."""
    return not any(w.hand_touches(n) or held(w, n) for n in names)


def at_start_of(w: World, name: str, start: tuple[float, float, float], tol: float) -> bool:
    return _xy_dist(w.pos(name), start) < tol and on_table(w, name) and free(w, name)


def in_bin(w: World, name: str) -> bool:
    bx, by, bhh, _ = w.objects["bin"].size
    c = w.pos("bin")
    p = w.pos(name)
    return abs(p[0] - c[0]) < bx and abs(p[1] - c[1]) < by and p[2] < c[2] + 2 * bhh


def above_bin(w: World, name: str) -> bool:
    bx, by, bhh, _ = w.objects["bin"].size
    c = w.pos("bin")
    p = w.pos(name)
    return abs(p[0] - c[0]) < bx and abs(p[1] - c[1]) < by and w.bottom_z(name) > c[2] + 2 * bhh


def covered(w: World, block: str) -> bool:
    """A cup stands on the table over ``block``."""
    r, _, wall = CUP_SIZE
    half = w.objects[block].size[0]
    for name in w.objects:
        if not name.startswith("cup_"):
            continue
        if (_xy_dist(w.pos(name), w.pos(block)) < r - wall - half
                and w.bottom_z(name) < TABLE_Z + 0.012 and not held(w, name)):
            return True
    return False


def peg_depth(w: World) -> tuple[float, bool]:
    """How far the peg's leading end is inside the socket, and whether it is within the bore."""
    hx, inner, _ = w.objects["socket"].size
    peg_half = w.objects["peg"].size[0]
    Rs, cs = w.mat("socket"), w.pos("socket")
    Rp, cp = w.mat("peg"), w.pos("peg")
    ends = [cp + s * peg_half * Rp[:, 0] for s in (-1, 1)]
    local = [Rs.T @ (e - cs) for e in ends]
    lead, tail = sorted(local, key=lambda v: abs(v[0]))
    side = 1.0 if tail[0] > 0 else -1.0
    depth = hx - side * lead[0]
    mouth = lead + (tail - lead) * ((side * hx - lead[0]) / (tail[0] - lead[0])) if tail[0] != lead[0] else lead
    bore = max(abs(lead[1]), abs(lead[2]), abs(mouth[1]), abs(mouth[2])) < inner
    return float(depth), bool(bore)


# --------------------------------------------------------------------------------------------------
# Per task
# --------------------------------------------------------------------------------------------------


def _pick(w: World, lay: Layout) -> list[Predicate]:
    t = lay.params["target"]

    def reach(w, lay):
        tip = None
        for arm in ("left", "right"):
            if w.finger_opening(arm) > 0.4:
                p = w.fingertip(arm)
                c = w.pos(t)
                if _xy_dist(p, c) < 0.03 and p[2] < c[2] + w.objects[t].rest_height + 0.02:
                    tip = p
        return tip is not None or held(w, t)

    return [reach, lambda w, lay: held(w, t), lambda w, lay: lifted(w, t, 0.10)]


def _stack(w: World, lay: Layout) -> list[Predicate]:
    top, base = lay.params["top"], lay.params["base"]

    def over(w, lay):
        gap = w.bottom_z(top) - (w.bottom_z(base) + 2 * w.objects[base].rest_height)
        return held(w, top) and _xy_dist(w.pos(top), w.pos(base)) < 0.025 and -0.005 < gap < 0.06

    return [
        lambda w, lay: held(w, top),
        lambda w, lay: lifted(w, top, 0.05),
        over,
        lambda w, lay: resting_on(w, top, base, 0.025) and on_table(w, base) and free(w, top),
    ]


def _swap(w: World, lay: Layout) -> list[Predicate]:
    red0, blue0 = lay.poses["red_block"], lay.poses["blue_block"]
    return [
        lambda w, lay: _xy_dist(w.pos("red_block"), red0) > 0.06,
        lambda w, lay: at_start_of(w, "blue_block", red0, 0.03),
        lambda w, lay: at_start_of(w, "blue_block", red0, 0.03) and at_start_of(w, "red_block", blue0, 0.03),
    ]


def _cover(w: World, lay: Layout) -> list[Predicate]:
    blocks = lay.params["order"]
    named = lay.params["named"]

    def count(w):
        return sum(covered(w, b) for b in blocks)

    def revealed(w, lay):
        others = [b for b in blocks if b != named]
        lifted_cup = any(
            held(w, c) and w.bottom_z(c) > TABLE_Z + 0.04 for c in w.objects if c.startswith("cup_")
        )
        return lifted_cup and not covered(w, named) and all(covered(w, b) for b in others)

    return [
        lambda w, lay: count(w) >= 1,
        lambda w, lay: count(w) >= 2,
        lambda w, lay: count(w) >= 3,
        revealed,
    ]


def _peg(w: World, lay: Layout) -> list[Predicate]:
    def both_lifted(w, lay):
        return (w.grasped("left", "socket") and w.grasped("right", "peg")
                and w.bottom_z("socket") > 0.05 and w.bottom_z("peg") > 0.05)

    def aligned(w, lay):
        depth, bore = peg_depth(w)
        return both_lifted(w, lay) and bore and depth > -0.01

    def inserted(w, lay):
        depth, bore = peg_depth(w)
        return both_lifted(w, lay) and bore and depth >= 0.03

    return [
        lambda w, lay: w.grasped("left", "socket"),
        lambda w, lay: w.grasped("right", "peg"),
        both_lifted,
        aligned,
        inserted,
    ]


def _tower(w: World, lay: Layout) -> list[Predicate]:
    def green_on_red(w, lay):
        return resting_on(w, "green_block", "red_block", 0.015) and on_table(w, "red_block")

    def tower(w, lay):
        return (green_on_red(w, lay) and resting_on(w, "blue_block", "green_block", 0.015)
                and free(w, "red_block", "green_block", "blue_block"))

    return [
        lambda w, lay: held(w, "green_block"),
        green_on_red,
        lambda w, lay: held(w, "blue_block") and green_on_red(w, lay),
        tower,
    ]


def _handover(w: World, lay: Layout) -> list[Predicate]:
    o = "red_bar"
    return [
        lambda w, lay: w.grasped("right", o),
        lambda w, lay: w.grasped("right", o) and w.bottom_z(o) > 0.05,
        lambda w, lay: w.grasped("right", o) and w.grasped("left", o) and w.bottom_z(o) > 0.05,
        lambda w, lay: w.grasped("left", o) and not w.grasped("right", o) and w.bottom_z(o) > 0.03,
        lambda w, lay: w.grasped("left", o) and above_bin(w, o),
        lambda w, lay: in_bin(w, o) and free(w, o),
    ]


def _bottles(w: World, lay: Layout) -> list[Predicate]:
    near, far = lay.params["near"], lay.params["far"]
    return [
        lambda w, lay: held(w, near) or held(w, far),
        lambda w, lay: (in_bin(w, near) and not held(w, near)) or (in_bin(w, far) and not held(w, far)),
        lambda w, lay: w.grasped("left", far) and not w.grasped("right", far),
        lambda w, lay: in_bin(w, near) and in_bin(w, far) and free(w, near, far),
    ]


_BUILDERS = {
    "pick_by_language": _pick,
    "stack_by_language": _stack,
    "swap_blocks": _swap,
    "cover_blocks": _cover,
    "insert_peg": _peg,
    "build_tower": _tower,
    "handover_to_bin": _handover,
    "bottles_to_bin": _bottles,
}


def stage_predicates(world: World, layout: Layout) -> list[Predicate]:
    """The predicates of ``layout.task``'s stages, in stage order."""
    return _BUILDERS[layout.task](world, layout)


__all__ = ["Predicate", "stage_predicates", "peg_depth", "in_bin", "covered"]
