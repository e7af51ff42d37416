"""A joint-position controller that reaches each per-step target within its control step.

robosuite's ``JOINT_POSITION`` controller jumps its set-point to the new target and damps against
the absolute joint velocity (``τ = M·(kp·e − kd·q̇) + bias``). At constant joint velocity v that
lags the target by ``kd·v/kp`` — about one whole control step at kp=1000 — so a chunk of rows at
the published per-step bound drifts a step behind, and the continuity guard (which compares each
new IK target with the *observed* joints) refuses rows 2..H.

Real position-controlled arms (the Panda's own joint interface included) are fed an interpolated
trajectory: the set-point moves linearly from the previous target to the new one over the control
period and the controller tracks its velocity. This controller does that:

    q_d(t) = q_prev + (q_goal − q_prev)·t/T,   v_d = (q_goal − q_prev)/T
    τ = M·(kp·(q_d − q) + kd·(v_d − q̇)) + bias

so at constant velocity the tracking error vanishes, and from rest it decays as ``v·t·e^(−ωt)``
(ω = √kp; 1.3e-2 rad after one 40 ms step at kp=2500 for a joint moving 0.09 rad a step).
robosuite rebuilds its controllers on every reset, so ``install`` runs after each reset.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _controller_class() -> type:
    from robosuite.controllers.parts.controller import Controller
    from robosuite.controllers.parts.generic.joint_pos import JointPositionController

    class RampJointPositionController(JointPositionController):
        """Linear set-point interpolation over the control period with velocity feed-forward."""

        control_period_s = 0.04

        def set_goal(self, action, set_qpos=None):  # noqa: D401 - robosuite's signature
            self.update()
            previous = getattr(self, "_ramp_goal", None)
            start = np.array(self.joint_pos if previous is None else previous, dtype=float)
            super().set_goal(action, set_qpos)
            goal = np.array(self.goal_qpos, dtype=float)
            self._ramp_start, self._ramp_goal = start, goal
            self._ramp_substeps = max(1, int(round(self.control_period_s / self.model_timestep)))
            self._ramp_index = 0
            self._ramp_velocity = (goal - start) / self.control_period_s

        def run_controller(self):
            if self.goal_qpos is None:
                self.update()
                self.set_goal(np.array(self.joint_pos))
            self.update()
            self._ramp_index = min(self._ramp_index + 1, self._ramp_substeps)
            fraction = self._ramp_index / self._ramp_substeps
            desired = self._ramp_start + fraction * (self._ramp_goal - self._ramp_start)
            accel = self.kp * (desired - self.joint_pos) + self.kd * (self._ramp_velocity - self.joint_vel)
            self.torques = np.dot(self.mass_matrix, accel) + self.torque_compensation
            Controller.run_controller(self)
            return self.torques

    return RampJointPositionController


_CLASS: type | None = None


def install(env: Any, control_hz: float) -> None:
    """Switch the arm's freshly built JOINT_POSITION controller to the ramped one (after each reset)."""
    global _CLASS
    if _CLASS is None:
        _CLASS = _controller_class()
    for robot in env.robots:
        for part in robot.composite_controller.part_controllers.values():
            if type(part).__name__ == "JointPositionController":
                part.__class__ = _CLASS
                part.control_period_s = 1.0 / float(control_hz)


__all__ = ["install"]
