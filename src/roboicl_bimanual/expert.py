"""Scripted privileged experts: waypoint scripts replanned from simulator state at every call.

A script is a list of ``Waypoint``s, each giving both arms a goal pose (a function of the
privileged ``World``) and a gripper target. ``plan(horizon)`` starts from the *observed* link-6
poses (the executor accumulates increments from there), steps towards the current waypoint's goals
within the speed limits, moves on once every arm has reached its goal and the waypoint's settle rows
are spent, and records which waypoint each planned row belongs to. On the next call it looks up how
many rows were really executed, so interrupted or rejected chunks resume where the robot is.
A waypoint may carry a ``check`` (say, "the cube is still held"); when it fails, the script jumps
back to its ``retry`` waypoint (a few times at most).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from roboicl_core.geometry import accumulate_pose, bounded_delta

from .scene import ARMS
from .suite import Layout
from .waypoints import MAX_RETRIES, Waypoint
from .world import World

# --------------------------------------------------------------------------------------------------
# The expert
# --------------------------------------------------------------------------------------------------


class ScriptedExpert:
    """Runs one waypoint script against a ``BimanualEmbodiment`` (privileged)."""

    def __init__(self, embodiment, build: Callable[[World, Layout], list[Waypoint]]):
        self._emb = embodiment
        self._build = build
        self.note = ""
        self.reset()

    def reset(self) -> None:
        self._waypoints = self._build(self._emb.world, self._emb.layout)
        self._labels = {}
        for i, wp in enumerate(self._waypoints):
            for label in (wp.label, *wp.aliases):
                self._labels.setdefault(label, i)
        self._idx = 0
        self._settle = 0
        self._goals: dict[int, dict[str, np.ndarray]] = {}
        self._trace: list[tuple[int, int]] = []
        self._plan_step = self._emb.step
        self._retries = 0
        self._restarts = 0
        self._done_since: int | None = None
        self._home = {arm: self._emb.world.ee_pose(arm) for arm in ARMS}
        self.note = self._waypoints[0].label if self._waypoints else "done"

    @property
    def done(self) -> bool:
        return self._idx >= len(self._waypoints)

    def home(self, arm: str) -> np.ndarray:
        return self._home[arm].copy()

    def _sync(self) -> None:
        executed = self._emb.step - self._plan_step
        if self._trace and executed > 0:
            self._idx, self._settle = self._trace[min(executed, len(self._trace) - 1)]
        w = self._emb.world
        self._idx = self._skipped(self._idx)
        while not self.done:
            wp = self._waypoints[self._idx]
            if wp.check is None or wp.check(w) or self._retries >= MAX_RETRIES:
                break
            self._retries += 1
            target = self._labels[wp.retry] if wp.retry else self._idx
            for i in range(target, len(self._waypoints)):
                self._goals.pop(i, None)
            self._idx, self._settle = target, 0
            if wp.retry is None:
                break
        self._maybe_restart()

    def _skipped(self, idx: int) -> int:
        """``idx``, or past the waypoints a ``skip_when`` that holds now passes over."""
        w = self._emb.world
        while idx < len(self._waypoints):
            wp = self._waypoints[idx]
            if wp.skip_when is None or not wp.skip_when(w):
                return idx
            idx += wp.skip
        return idx

    def _maybe_restart(self) -> None:
        """Start the script over from the current scene when it finished but the task is unsolved.

        A placed block that slid off the tower leaves the script "done" with nothing left to do; a
        policy that looks at the scene tries again instead of holding still until the step limit.
        """
        if not self.done:
            self._done_since = None
            return
        if self._done_since is None:
            self._done_since = self._emb.step
        if (self._restarts >= MAX_RESTARTS or self._emb.step - self._done_since < RESTART_AFTER_STEPS
                or self._emb.progress().success):
            return
        self._restarts += 1
        home, restarts = self._home, self._restarts
        self.reset()
        self._home, self._restarts = home, restarts

    def _goal(self, i: int, virtual: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if i >= len(self._waypoints):  # finished: keep commanding the last goals (no sag creep)
            return self._goal(len(self._waypoints) - 1, virtual) if self._waypoints else virtual
        wp = self._waypoints[i]
        if wp.track or i not in self._goals:
            w = self._emb.world
            goals = {}
            for arm in ARMS:
                prev = self._goals.get(i - 1, {}).get(arm)
                if prev is None:
                    prev = self._home[arm] if i == 0 else virtual[arm].copy()
                if arm in wp.poses:
                    goals[arm] = self._reachable(arm, np.asarray(wp.poses[arm](w, prev), float))
                elif wp.track and i in self._goals:
                    goals[arm] = self._goals[i][arm]
                else:
                    goals[arm] = prev
            self._goals[i] = goals
        return self._goals[i]

    def _reachable(self, arm: str, goal: np.ndarray) -> np.ndarray:
        """``goal`` inside the workspace box, or the closest pose the arm can reach beyond its reach.

        A back-off or carry height near the edge of the ViperX's reach (or a carried pose near the
        box's edge) is fine noise-free, but a few millimetres of policy noise push it out, and a goal
        the executor refuses is never reached, so the script would stall on it.
        """
        goal = np.array(goal, float)
        box = self._emb.spec.workspace_box()
        if box is not None:
            goal[:3] = np.clip(goal[:3], box[0] + BOX_MARGIN_M, box[1] - BOX_MARGIN_M)
        chain = self._emb._require_scene().chains[arm]
        res = chain.solve(goal, self._emb.joint_state()[arm], iterations=REACH_ITERATIONS)
        if res.success or res.reached_pose is None:
            return goal
        # Keep a margin inside the boundary: the solve's closest pose, pulled 1 cm further back.
        reached = np.asarray(res.reached_pose, float)
        back = reached[:3] - goal[:3]
        norm = float(np.linalg.norm(back))
        if norm > 1e-9:
            reached[:3] = reached[:3] + REACH_MARGIN_M * back / norm
        return reached

    def plan(self, horizon: int) -> np.ndarray:
        self._sync()
        w = self._emb.world
        virtual = {arm: w.ee_pose(arm) for arm in ARMS}
        grippers = self._emb.gripper_commands
        rows = np.zeros((horizon, 7 * len(ARMS)))
        idx, settle = self._idx, self._settle
        trace = [(idx, settle)]
        for k in range(horizon):
            finished = idx >= len(self._waypoints)
            wp = self._waypoints[min(idx, len(self._waypoints) - 1)] if self._waypoints else None
            if wp is not None:
                goals = self._goal(idx, virtual)
                grippers.update(wp.grippers)
                reached = True
                for a, arm in enumerate(ARMS):
                    delta, at_goal = bounded_delta(virtual[arm], goals[arm], wp.speed, wp.turn)
                    virtual[arm] = accumulate_pose(virtual[arm], delta)
                    rows[k, 7 * a : 7 * a + 6] = delta
                    reached &= at_goal
                if reached and not finished:
                    if settle >= wp.settle:
                        idx, settle = self._skipped(idx + 1), 0
                    else:
                        settle += 1
            for a, arm in enumerate(ARMS):
                rows[k, 7 * a + 6] = grippers[arm]
            trace.append((idx, settle))
        self._trace = trace
        self._plan_step = self._emb.step
        current = self._waypoints[self._idx].label if not self.done else "done: hold still"
        self.note = f"scripted expert: {current}"
        return rows


#: IK iterations when checking that a waypoint goal is reachable (a far goal from the current joints).
REACH_ITERATIONS = 100
#: How far inside the reachable boundary an unreachable goal is moved.
REACH_MARGIN_M = 0.01
#: How far inside the workspace box every goal is kept.
BOX_MARGIN_M = 0.005
#: Steps the script waits, finished but with the task unsolved, before it starts over from the scene.
RESTART_AFTER_STEPS = 15
#: How many times a finished script starts over.
MAX_RESTARTS = 2


def expert_for(embodiment) -> ScriptedExpert:
    from .scripts import SCRIPTS

    return ScriptedExpert(embodiment, SCRIPTS[embodiment.task.name])
