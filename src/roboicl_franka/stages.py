"""Privileged stage predicates of the Franka tasks, read from the robosuite simulator.

Each task's last stage is robosuite's own ``env._check_success()``; the earlier stages are the
milestones its staged rewards describe. A ``StageTracker`` keeps the stages an episode has reached
(monotone: the score is the score of the highest stage reached so far, RoboDojo's "transition" mode).
Nothing here ever reaches a model request.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from roboicl_core.types import Progress, TaskSpec

LIFT_MARGIN_M = 0.04
"""robosuite's lift test: the object is this far above the table top."""
ALIGN_RADIUS_M = 0.02
DOOR_AJAR_RAD = np.radians(5.0)
LATCH_RELEASE_RAD = 1.2
"""|latch angle| beyond which the door swings free (measured: 1.17 rad still holds, 1.24 opens)."""


def _gripper(env: Any) -> Any:
    return env.robots[0].gripper["right"]


def _body_pos(env: Any, body_id: int) -> np.ndarray:
    return np.array(env.sim.data.body_xpos[body_id])


def _grasping(env: Any, obj: Any) -> bool:
    return bool(env._check_grasp(gripper=_gripper(env), object_geoms=obj))


def _table_z(env: Any) -> float:
    return float(env.model.mujoco_arena.table_offset[2])


# Each predicate function maps (env, episode memory) -> {stage name: reached now}.
Predicates = Callable[[Any, dict], dict[str, bool]]


def _lift(env: Any, memo: dict) -> dict[str, bool]:
    return {"grasped": _grasping(env, env.cube), "lifted": bool(env._check_success())}


def _stack(env: Any, memo: dict) -> dict[str, bool]:
    a = _body_pos(env, env.cubeA_body_id)
    b = _body_pos(env, env.cubeB_body_id)
    lifted = a[2] > _table_z(env) + LIFT_MARGIN_M
    return {
        "grasped": _grasping(env, env.cubeA),
        "lifted": bool(lifted),
        "aligned": bool(lifted and a[2] > b[2] and np.linalg.norm(a[:2] - b[:2]) < ALIGN_RADIUS_M),
        "stacked": bool(env._check_success()),
    }


def can_object(env: Any) -> Any:
    return env.objects[env.object_id]


def can_target(env: Any) -> np.ndarray:
    """Centre of the can's target compartment (robosuite's ``target_bin_placements``)."""
    return np.array(env.target_bin_placements[env.object_id])


def _pick_place_can(env: Any, memo: dict) -> dict[str, bool]:
    obj = can_object(env)
    p = _body_pos(env, env.obj_body_id[obj.name])
    start_z = memo.setdefault("can_start_z", float(p[2]))
    target = can_target(env)
    over = bool(
        abs(p[0] - target[0]) < env.bin_size[0] / 4.0
        and abs(p[1] - target[1]) < env.bin_size[1] / 4.0
        and p[2] > env.bin2_pos[2]
    )
    return {
        "grasped": _grasping(env, obj),
        "lifted": bool(p[2] > start_z + 0.10),
        "over_target": over,
        "placed": bool(env._check_success()),
    }


def square_nut(env: Any) -> Any:
    return env.nuts[env.nut_id]


def _nut_assembly_square(env: Any, memo: dict) -> dict[str, bool]:
    nut = square_nut(env)
    p = _body_pos(env, env.obj_body_id[nut.name])
    peg = _body_pos(env, env.peg1_body_id)
    return {
        "grasped": _grasping(env, nut),
        "lifted": bool(p[2] > _table_z(env) + LIFT_MARGIN_M),
        "aligned": bool(np.linalg.norm(p[:2] - peg[:2]) < ALIGN_RADIUS_M),
        "placed": bool(env._check_success()),
    }


def _door(env: Any, memo: dict) -> dict[str, bool]:
    handle_geoms = [g for g in env.door.contact_geoms if "handle" in g]
    touching = bool(env.check_contact(_gripper(env), handle_geoms))
    hinge = float(env.sim.data.qpos[env.hinge_qpos_addr])
    if getattr(env, "use_latch", False):
        latch = abs(float(env.sim.data.qpos[env.handle_qpos_addr]))
        unlatched = latch > LATCH_RELEASE_RAD or hinge > 0.05
    else:
        unlatched = touching
    return {
        "handle_touched": touching,
        "unlatched": bool(unlatched),
        "ajar": bool(hinge > DOOR_AJAR_RAD),
        "opened": bool(env._check_success()),
    }


PREDICATES: dict[str, Predicates] = {
    "lift": _lift,
    "stack": _stack,
    "pick_place_can": _pick_place_can,
    "nut_assembly_square": _nut_assembly_square,
    "door": _door,
}


class StageTracker:
    """The stages one episode has reached so far, updated after every control step."""

    def __init__(self, task: TaskSpec) -> None:
        if task.name not in PREDICATES:
            raise KeyError(f"no stage predicates for task {task.name!r}")
        self.task = task
        self._predicates = PREDICATES[task.name]
        self._names = [s.name for s in task.stages]
        self.reached: set[str] = set()
        self.memo: dict = {}

    def reset(self) -> None:
        self.reached = set()
        self.memo = {}

    def update(self, env: Any) -> Progress:
        now = self._predicates(env, self.memo)
        if set(now) != set(self._names):
            raise RuntimeError(
                f"stage predicates of {self.task.name!r} give {sorted(now)}, the task lists {self._names}"
            )
        self.reached.update(n for n, hit in now.items() if hit)
        return self.progress()

    def progress(self) -> Progress:
        stages = tuple(s.name for s in self.task.stages if s.name in self.reached)
        score = max((s.score for s in self.task.stages if s.name in self.reached), default=0.0)
        final = self.task.stages[-1].name
        return Progress(score=float(score), stages=stages, success=final in self.reached)


__all__ = ["PREDICATES", "StageTracker", "can_object", "can_target", "square_nut"]
