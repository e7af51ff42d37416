"""``embodiment=fivedof``: a 5-joint MuJoCo arm with a parallel gripper and two cameras.

Five joints (waist, shoulder, elbow, wrist pitch, wrist roll) cannot meet every 6-D pose the model
asks for, so the IK is the core's ``KinematicChain`` with ``position_priority``: the grip point is
reached exactly and the orientation as closely as the joints allow (a top-down grasp at any yaw is
always reachable: the waist sets the arm's plane, the wrist roll the fingers' direction). The
controlled point is the ``grip`` site between the fingertips, given to the chain as ``tip_offset``.

Control runs at 25 Hz: one ``apply`` sets the position-actuator targets and steps 20 substeps of
2 ms; the links are gravity-compensated, so a held target does not sag.
"""

from __future__ import annotations

import atexit
import math
import os
import weakref
from collections.abc import Mapping

os.environ.setdefault("MUJOCO_GL", "egl")  # headless machines; must precede the mujoco import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from roboicl_core.contracts import Expert  # noqa: E402
from roboicl_core.kinematics import KinematicChain  # noqa: E402
from roboicl_core.types import (  # noqa: E402
    ArmSpec,
    ArmState,
    CameraCalibration,
    CameraSpec,
    EmbodimentSpec,
    FloatArray,
    IKResult,
    ImageArray,
    Observation,
    Progress,
    RobotState,
    TaskSpec,
)

from .tasks import BLOCK_HALF_M, EMBODIMENT, LIFT_M, TASKS, Layout, make_layout  # noqa: E402

ARM = "arm"
JOINTS = ("waist", "shoulder", "elbow", "wrist_pitch", "wrist_roll")
FINGERS = ("finger_left", "finger_right")
SUBSTEPS = 20  # 20 x 2 ms = one 40 ms control step
FINGER_TRAVEL_M = 0.035
SETTLE_STEPS = 10
"""Control steps after placing the block, before step 0, so it comes to rest."""
SCENE_FILE = os.path.join(os.path.dirname(__file__), "scene.xml")

#: The start pose: grip point at (0.3, 0, 0.15), pointing straight down, fingers opening along y
#: (solved once with the chain's IK and rounded).
HOME_Q = np.array([0.0, 0.4534, 0.2859, 0.8315, 0.0])

DESCRIPTION = (
    "A 5-joint arm (waist, shoulder, elbow, wrist pitch, wrist roll) with a two-finger gripper stands "
    "at the world origin on a table whose top is z=0. World frame: +x away from the arm's base towards "
    "the front camera, +y to the arm's left, +z up; metres. The controlled point is the grip point "
    "between the fingertips; at the start it is at (0.3, 0, 0.15), pointing straight down, fingers "
    "opening along world y. With five joints the arm always reaches the commanded position, but only "
    "orientations that keep the gripper in the vertical plane through the base: pointing straight down "
    "and turning about the vertical is always possible, tilting sideways is not. Each action row is "
    "[dx, dy, dz, rx, ry, rz, gripper]: a world-frame translation increment of the grip point (metres), "
    "a world-frame rotation-vector increment (radians) and an absolute gripper target (1 open, 0 closed)."
)


def fivedof_spec(width: int, height: int, wrist_camera: bool) -> EmbodimentSpec:
    """The arm's public description; ``width`` x ``height`` is each camera's image size."""
    cameras = [CameraSpec("front", width, height, role="front view across the table")]
    if wrist_camera:
        cameras.append(CameraSpec("wrist", width, height, role="on the hand, looking past the fingers"))
    return EmbodimentSpec(
        name=EMBODIMENT,
        description=DESCRIPTION,
        arms=(ArmSpec(ARM, JOINTS, controlled_frame="grip", state_prefix=""),),
        cameras=tuple(cameras),
        control_hz=25.0,
        max_translation_m=0.02,
        max_rotation_rad=0.06,  # rotations in the arm's plane at 0.1 rad a step outrun the wrist (bound_probe)
        head_camera="front",
        workspace_low=(0.12, -0.35, 0.008),
        workspace_high=(0.5, 0.35, 0.35),
    )


_LIVE: weakref.WeakSet[FiveDofArm] = weakref.WeakSet()
"""Live arms, closed at interpreter exit: an EGL renderer left to ``__del__`` prints an EGLError."""


def _close_live() -> None:
    for arm in list(_LIVE):
        arm.close()


class FiveDofArm:
    """The fivedof robot; implements ``roboicl_core.contracts.Embodiment``.

    Options:
        width: camera image width in pixels (at least 16)
        height: camera image height in pixels (at least 16)
        render: render camera images at decision points (false: state only, for tests)
        ik_iterations: IK iterations per control step (at least 1)
        wrist_camera: add the hand camera beside the front one
    """

    def __init__(self, width: int = 256, height: int = 192, render: bool = True, ik_iterations: int = 3,
                 wrist_camera: bool = True) -> None:
        for key, value in (("width", width), ("height", height), ("ik_iterations", ik_iterations)):
            if value < (1 if key == "ik_iterations" else 16):  # the core already checked the type
                raise ValueError(f"embodiment.{key}={value!r} is too small")
        self.spec = fivedof_spec(width, height, wrist_camera)
        self._size, self._render_enabled, self._ik_iterations = (width, height), render, ik_iterations
        self.model = mujoco.MjModel.from_xml_path(SCENE_FILE)
        self.model.vis.global_.offwidth, self.model.vis.global_.offheight = max(width, 640), max(height, 480)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINTS])
        self._arm_act = np.array([m.actuator(n).id for n in JOINTS])
        self._finger_act = np.array([m.actuator(n).id for n in FINGERS])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGERS])
        self._finger_geoms = {m.geom(n).id for n in FINGERS}
        self._grip = m.site("grip").id
        self._block_body, self._block_geom = m.body("block").id, m.geom("block").id
        self._block_qadr = int(m.jnt_qposadr[m.joint("block").id])
        site = self._grip
        self.chain = KinematicChain.from_mujoco(m, "base", "hand", JOINTS, position_priority=True,
                                                tip_offset=np.r_[m.site_pos[site], m.site_quat[site]])
        self.periodic_joints = {ARM: self.chain.periodic.tolist()}
        self._renderer: mujoco.Renderer | None = None
        self._task: TaskSpec | None = None
        self.layout: Layout = make_layout(0)
        """The current layout (privileged: the expert reads it)."""
        self.step, self._gripper = 0, 1.0
        self._reached: list[str] = []
        mujoco.mj_forward(m, self.data)  # camera poses are valid before the first reset
        _LIVE.add(self)

    # ----- contract -------------------------------------------------------------------------------

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        """Start ``task`` on ``layout``; the scene is deterministic per layout (``seed`` changes nothing)."""
        if task.name not in {t.name for t in TASKS}:
            raise LookupError(f"the {EMBODIMENT} embodiment has no task {task.name!r}")
        self._task, self.layout = task, make_layout(int(layout))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = d.ctrl[self._arm_act] = HOME_Q
        d.qpos[self._finger_qadr] = FINGER_TRAVEL_M
        self._set_gripper(1.0)
        (x, y), yaw = self.layout.block_xy, self.layout.block_yaw
        d.qpos[self._block_qadr: self._block_qadr + 7] = [x, y, BLOCK_HALF_M, math.cos(yaw / 2), 0, 0,
                                                          math.sin(yaw / 2)]
        mujoco.mj_step(m, d, nstep=SETTLE_STEPS * SUBSTEPS)
        mujoco.mj_forward(m, d)
        self.step, self._reached = 0, []
        return self.observe(render=True)

    def observe(self, render: bool = True) -> Observation:
        state = RobotState({ARM: ArmState(self.data.qpos[self._qadr].copy(), self._gripper, self.ee_pose())})
        images = {cam.name: self._render(cam.name) for cam in self.spec.cameras} if render and self._render_enabled else {}
        return Observation(step=self.step, state=state, images=images)

    def joint_state(self) -> dict[str, FloatArray]:
        return {ARM: self.data.qpos[self._qadr].copy()}

    def solve_ik(self, targets: Mapping[str, FloatArray], seed_q: Mapping[str, FloatArray]) -> dict[str, IKResult]:
        return {arm: self.chain.solve(np.asarray(t, float), np.asarray(seed_q[arm], float),
                                      iterations=self._ik_iterations) for arm, t in targets.items()}

    def apply(self, joint_targets: Mapping[str, FloatArray], grippers: Mapping[str, float]) -> None:
        self.data.ctrl[self._arm_act] = np.asarray(joint_targets[ARM], dtype=float)
        self._set_gripper(float(grippers[ARM]))
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        mujoco.mj_forward(self.model, self.data)  # body poses of the state the step ended in
        self.step += 1
        self._update_progress()

    def calibration(self) -> dict[str, CameraCalibration]:
        out = {}
        width, height = self._size
        for cam in self.spec.cameras:
            cid = self.model.camera(cam.name).id
            f = 0.5 * height / math.tan(0.5 * math.radians(float(self.model.cam_fovy[cid])))
            K = np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])
            T = np.eye(4)  # MuJoCo's camera frame is already the OpenGL one
            T[:3, :3], T[:3, 3] = self.data.cam_xmat[cid].reshape(3, 3), self.data.cam_xpos[cid]
            out[cam.name] = CameraCalibration(cam.name, K, T, width, height)
        return out

    def progress(self) -> Progress:
        task = self._require_task()
        reached = task.stages[: len(self._reached)]  # stages are reached in order
        return Progress(score=float(reached[-1].score if reached else 0.0), stages=tuple(self._reached),
                        success=len(reached) == len(task.stages))

    def expert(self) -> Expert:
        from .expert import LiftBlockExpert

        return LiftBlockExpert(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ----- privileged helpers (the expert and the stage predicates; never the model) -------------

    def ee_pose(self) -> FloatArray:
        """The grip point's world pose ``[x, y, z, qw, qx, qy, qz]``."""
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self._grip])
        return np.concatenate([self.data.site_xpos[self._grip], quat])

    def block_position(self) -> FloatArray:
        return np.array(self.data.xpos[self._block_body], dtype=float)

    def fingers_touching_block(self) -> int:
        touching: set[int] = set()
        for c in self.data.contact[: self.data.ncon]:
            pair = {int(c.geom1), int(c.geom2)}
            if self._block_geom in pair:
                touching |= pair & self._finger_geoms
        return len(touching)

    # ----- internals ------------------------------------------------------------------------------

    def _require_task(self) -> TaskSpec:
        if self._task is None:
            raise RuntimeError(f"call reset(task, layout, seed) before using the {EMBODIMENT} embodiment")
        return self._task

    def _render(self, camera: str) -> ImageArray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._size[1], self._size[0])
            # Registered after mujoco's EGL module registered its shutdown (with the first renderer):
            # exit hooks run last-in first-out, so ours closes the renderers first. Once is enough.
            atexit.unregister(_close_live)
            atexit.register(_close_live)
        self._renderer.update_scene(self.data, camera=camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # costly, tells a VLM nothing
        return np.array(self._renderer.render(), dtype=np.uint8)

    def _set_gripper(self, g: float) -> None:
        self._gripper = min(1.0, max(0.0, g))
        self.data.ctrl[self._finger_act] = self._gripper * FINGER_TRAVEL_M

    def _update_progress(self) -> None:
        # Transition mode: a stage counts once its predicate holds after the stage before it.
        d = self.ee_pose()[:3] - self.block_position()
        held = self._gripper < 0.5 and self.fingers_touching_block() == 2
        predicates = (
            self._gripper >= 0.5 and float(np.hypot(d[0], d[1])) <= 0.02 and abs(float(d[2])) <= 0.025,
            held,
            held and float(self.block_position()[2]) >= BLOCK_HALF_M + LIFT_M,
        )
        task = self._require_task()
        while len(self._reached) < len(task.stages) and predicates[len(self._reached)]:
            self._reached.append(task.stages[len(self._reached)].name)
