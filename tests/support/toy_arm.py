"""A small but real MuJoCo embodiment for tests: one 6-DoF arm, a two-finger gripper, one camera.

It implements the ``roboicl_core.contracts.Embodiment`` contract with the same machinery the real
plugins use (position actuators, 25 Hz control of 20 x 2 ms substeps, per-step IK through
``KinematicChain.from_mujoco``), so executor and episode-loop tests run the real code path in a few
milliseconds per step. One task: ``reach`` (score 100 when the tool is within 2 cm of a target).

    arm = ToyArm()                     # at its home pose, step 0, no renderer yet
    obs = arm.reset(arm.task, layout=0, seed=0)
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Mapping  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from roboicl_core.kinematics import KinematicChain  # noqa: E402
from roboicl_core.types import (  # noqa: E402
    ArmSpec,
    ArmState,
    CameraCalibration,
    CameraSpec,
    EmbodimentSpec,
    IKResult,
    Observation,
    Progress,
    RobotState,
    Stage,
    TaskSpec,
)

JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")
HOME_Q = np.array([0.0, 0.4, 0.5, 0.0, 0.6, 0.0])
FINGER_OPEN_M = 0.04  # the finger slide range in toy_arm.xml
REACH_RADIUS_M = 0.02
CONTROL_HZ = 25.0
SUBSTEPS = 20
IMAGE_W, IMAGE_H = 64, 48

#: The MJCF model: links, joints, actuators, the camera and the target site.
TOY_ARM_XML_PATH = Path(__file__).with_name("toy_arm.xml")
TOY_ARM_XML = TOY_ARM_XML_PATH.read_text()


def load_model() -> mujoco.MjModel:
    """The toy arm's compiled model, with an offscreen buffer the size of its camera image."""
    model = mujoco.MjModel.from_xml_path(str(TOY_ARM_XML_PATH))
    model.vis.global_.offwidth, model.vis.global_.offheight = IMAGE_W, IMAGE_H
    return model


REACH_TASK = TaskSpec(
    name="reach",
    embodiment="toy_arm",
    category="Precision",
    instruction="Move the gripper to the red ball.",
    description="A red ball floats in front of the arm. Bring the gripper's tool frame onto it.",
    stages=(Stage("reached", 100.0, "the tool frame is within 2 cm of the red ball"),),
    step_limit=100,
)

TOY_ARM_SPEC = EmbodimentSpec(
    name="toy_arm",
    description=(
        "A single 6-joint arm on a post at the world origin with a two-finger gripper; "
        "+x points away from the base towards the camera, +z up."
    ),
    arms=(ArmSpec("arm", JOINTS, "link6", state_prefix=""),),
    cameras=(CameraSpec("front", IMAGE_W, IMAGE_H, role="front view"),),
    control_hz=CONTROL_HZ,
    head_camera="front",
)


class ReachExpert:
    """Privileged scripted expert: straight-line steps towards the target at 90 % of the bound."""

    def __init__(self, arm: ToyArm) -> None:
        self.arm = arm

    def reset(self) -> None:
        pass

    def plan(self, horizon: int) -> np.ndarray:
        spec = self.arm.spec
        step_len = 0.9 * spec.max_translation_m
        pos = self.arm.ee_pose()[:3].copy()
        rows = np.zeros((horizon, spec.action_dim))
        for i in range(horizon):
            d = self.arm.target - pos
            dist = float(np.linalg.norm(d))
            move = d if dist <= step_len else d * (step_len / dist)
            rows[i, :3] = move
            rows[i, 6] = 1.0
            pos = pos + move
        return rows


class ToyArm:
    """The toy embodiment. ``ToyArm()`` is ready to use at step 0 in its home pose."""

    def __init__(self, spec: EmbodimentSpec = TOY_ARM_SPEC, task: TaskSpec = REACH_TASK) -> None:
        self.spec = spec
        self.task = task
        self.model = load_model()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINTS])
        self._dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in JOINTS])
        self._arm_act = np.array([m.actuator(f"a{i}").id for i in range(1, 7)])
        self._finger_act = np.array([m.actuator("af_l").id, m.actuator("af_r").id])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ("finger_l", "finger_r")])
        self._tool = m.body("link6").id
        self._target_site = m.site("target").id
        self._camera = m.camera("front").id
        self.chain = KinematicChain.from_mujoco(m, "base", "link6", JOINTS)
        self.ik_iterations = 3
        self.periodic_joints = {"arm": self.chain.periodic.tolist()}
        self._renderer: mujoco.Renderer | None = None
        self.target = np.array(m.site_pos[self._target_site])
        self._home()

    # ----- episode -------------------------------------------------------------------------------

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        rng = np.random.default_rng(layout)
        # Targets stay inside the easy part of the workspace: 10-25 cm from the home tool pose.
        self.target = np.array(
            [rng.uniform(0.3, 0.45), rng.uniform(-0.15, 0.15), rng.uniform(0.25, 0.45)]
        )
        self.model.site_pos[self._target_site] = self.target
        self._home()
        return self.observe(render=True)

    def _home(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = HOME_Q
        self.data.ctrl[self._arm_act] = HOME_Q
        self.data.ctrl[self._finger_act] = FINGER_OPEN_M
        self.data.qpos[self._finger_qadr] = FINGER_OPEN_M
        mujoco.mj_forward(self.model, self.data)
        self.step = 0
        self.gripper = 1.0

    # ----- state ---------------------------------------------------------------------------------

    def ee_pose(self) -> np.ndarray:
        return np.r_[self.data.xpos[self._tool], self.data.xquat[self._tool]]

    def joint_state(self) -> dict[str, np.ndarray]:
        return {"arm": self.data.qpos[self._qadr].copy()}

    def observe(self, render: bool = True) -> Observation:
        state = RobotState(
            {"arm": ArmState(self.data.qpos[self._qadr].copy(), self.gripper, self.ee_pose())}
        )
        images = {"front": self.render()} if render else {}
        return Observation(step=self.step, state=state, images=images)

    def render(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, IMAGE_H, IMAGE_W)
        self._renderer.update_scene(self.data, camera=self._camera)
        return self._renderer.render().copy()

    # ----- control -------------------------------------------------------------------------------

    def solve_ik(
        self, targets: Mapping[str, np.ndarray], seed_q: Mapping[str, np.ndarray]
    ) -> dict[str, IKResult]:
        return {
            arm: self.chain.solve(targets[arm], seed_q[arm], iterations=self.ik_iterations)
            for arm in targets
        }

    def apply(self, joint_targets: Mapping[str, np.ndarray], grippers: Mapping[str, float]) -> None:
        self.data.ctrl[self._arm_act] = np.asarray(joint_targets["arm"], dtype=float)
        self.gripper = float(grippers["arm"])
        self.data.ctrl[self._finger_act] = self.gripper * FINGER_OPEN_M
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        # mj_step leaves kinematics at the pre-integration state; refresh poses (and cameras).
        mujoco.mj_forward(self.model, self.data)
        self.step += 1

    # ----- privileged ----------------------------------------------------------------------------

    def progress(self) -> Progress:
        reached = float(np.linalg.norm(self.ee_pose()[:3] - self.target)) <= REACH_RADIUS_M
        return Progress(score=100.0 if reached else 0.0, stages=("reached",) if reached else (),
                        success=reached)

    def expert(self) -> ReachExpert:
        return ReachExpert(self)

    def calibration(self) -> dict[str, CameraCalibration]:
        fovy = np.deg2rad(float(self.model.cam_fovy[self._camera]))
        f = 0.5 * IMAGE_H / np.tan(0.5 * fovy)
        K = np.array([[f, 0.0, IMAGE_W / 2], [0.0, f, IMAGE_H / 2], [0.0, 0.0, 1.0]])
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[self._camera].reshape(3, 3)
        T[:3, 3] = self.data.cam_xpos[self._camera]
        return {"front": CameraCalibration("front", K, T, IMAGE_W, IMAGE_H)}

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


__all__ = ["HOME_Q", "JOINTS", "REACH_TASK", "TOY_ARM_SPEC", "TOY_ARM_XML", "TOY_ARM_XML_PATH", "ReachExpert", "ToyArm",
           "load_model"]
