"""``embodiment=example_arm``: a single 6-DoF MuJoCo arm with a parallel gripper and ONE camera.

Its action layout differs from the built-in robots: one arm block ``[dx, dy, dz, rx, ry, rz,
gripper]`` (d_a = 7) and a single ``front`` camera, so requests hold one image per observation.
Everything between the model's ``act`` call and the joints is the core's: the executor accumulates
world-frame targets, ``solve_ik`` uses ``roboicl_core.kinematics.KinematicChain`` built from this
MuJoCo model, and the guards and receipts are the ones every embodiment gets.

Control runs at 25 Hz: one ``apply`` sets the position-actuator targets and steps 20 substeps of
2 ms. The arm bodies are gravity-compensated, so a held joint target does not sag and the tracking
residual the model reads is about motion, not gravity. Images render only at decision points.
"""

from __future__ import annotations

import atexit
import math
import os
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")  # headless machines; must precede the mujoco import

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
    TaskSpec,
)

from .tasks import (  # noqa: E402
    CUBE_HALF_M,
    EMBODIMENT,
    PLACE_TOLERANCE_M,
    TASKS_BY_NAME,
    Layout,
    make_layout,
)

ARM = "arm"
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "forearm_roll", "wrist_pitch", "wrist_roll")
FINGERS = ("finger_left", "finger_right")
CONTROLLED_BODY = "tcp"
CAMERA = "front"
CONTROL_HZ = 25.0
SUBSTEPS = 20  # 20 x 2 ms = one 40 ms control step
IK_ITERATIONS = 3
FINGER_TRAVEL_M = 0.04
"""Slide travel of each finger from closed (0) to fully open."""
SETTLE_STEPS = 10
"""Physics control steps after placing the objects, before step 0, so the cube comes to rest."""

#: Joint positions of the start pose: the grip point at (0.35, 0, 0.22), pointing straight down,
#: fingers opening along world y (solved once with the chain's IK and rounded).
HOME_Q = np.array([0.0, 0.2404, 0.1399, 0.0, 1.1905, 0.0])

DESCRIPTION = (
    "A single 6-joint arm with a two-finger parallel gripper stands at the world origin on a table "
    "whose top is z=0. World frame: +x points away from the arm's base towards the camera, +y to "
    "the arm's left, +z up; metres. The controlled point is the grip point midway between the "
    "fingertips; at the start it is at (0.35, 0, 0.22) with the gripper pointing straight down and "
    "the fingers opening along world y. Each action row is [dx, dy, dz, rx, ry, rz, gripper]: a "
    "world-frame translation increment of the grip point (metres), a world-frame rotation-vector "
    "increment (radians) and an absolute gripper target (1 open, 0 closed). One camera, 'front', "
    "stands across the table facing the arm."
)


def example_arm_spec(width: int = 640, height: int = 480) -> EmbodimentSpec:
    """The arm's public description; ``width`` x ``height`` is the camera image size."""
    return EmbodimentSpec(
        name=EMBODIMENT,
        description=DESCRIPTION,
        arms=(ArmSpec(ARM, JOINTS, controlled_frame=CONTROLLED_BODY, state_prefix=""),),
        cameras=(CameraSpec(CAMERA, width, height, role="front view across the table"),),
        control_hz=CONTROL_HZ,
        head_camera=CAMERA,
        workspace_low=(0.05, -0.45, 0.008),
        workspace_high=(0.65, 0.45, 0.50),
    )


#: The MJCF scene: table, arm, gripper, camera, a free red cube and a green pad (visual only).
SCENE_FILE = Path(__file__).with_name("scene.xml")


def load_scene(width: int, height: int) -> mujoco.MjModel:
    """The compiled scene, its offscreen buffer large enough for ``width`` x ``height`` images."""
    model = mujoco.MjModel.from_xml_path(str(SCENE_FILE))
    model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    return model


#: Live embodiments, closed at interpreter exit: an EGL renderer left to ``__del__`` during
#: teardown prints "Exception ignored in Renderer.__del__ ... EGLError".
_LIVE: weakref.WeakSet[ExampleArm] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_live() -> None:
    for arm in list(_LIVE):
        arm.close()


class UnknownTaskError(LookupError):
    """A task this embodiment does not provide."""


class ExampleArm:
    """The example plugin's robot; implements ``roboicl_core.contracts.Embodiment``."""

    def __init__(self, width: int = 640, height: int = 480, render: bool = True,
                 ik_iterations: int = IK_ITERATIONS) -> None:
        for key, value, low in (("width", width, 16), ("height", height, 16), ("ik_iterations", ik_iterations, 1)):
            if value < low:  # the core checked the type against this signature
                raise ValueError(f"embodiment.{key}={value!r} is not valid; use an integer >= {low}.")
        self.spec = example_arm_spec(width, height)
        self._width, self._height = width, height
        self._render_enabled = bool(render)
        self._ik_iterations = ik_iterations
        self.model = load_scene(width, height)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINTS])
        self._arm_act = np.array([m.actuator(n).id for n in JOINTS])
        self._finger_act = np.array([m.actuator(n).id for n in FINGERS])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGERS])
        self._finger_geoms = {m.geom(n).id for n in FINGERS}
        self._tcp = m.body(CONTROLLED_BODY).id
        self._cube_body = m.body("cube").id
        self._cube_geom = m.geom("cube").id
        self._cube_qadr = int(m.jnt_qposadr[m.joint("cube").id])
        self._pad_body = m.body("pad").id
        self._camera = m.camera(CAMERA).id
        self.chain = KinematicChain.from_mujoco(m, "base", CONTROLLED_BODY, JOINTS)
        # Every joint is limited, so no joint difference wraps at 2π (the executor reads this).
        self.periodic_joints = {ARM: self.chain.periodic.tolist()}
        self._renderer: mujoco.Renderer | None = None
        self._task: TaskSpec | None = None
        self._layout: Layout | None = None
        self._step = 0
        self._gripper = 1.0
        self._reached: list[str] = []
        # Stage predicates per task, in stage order (privileged simulator state).
        self._predicates = {"place_cube": (self._reach, self._grasp, self._lift, self._place_done)}
        mujoco.mj_forward(self.model, self.data)  # camera poses are valid before the first reset
        _LIVE.add(self)

    # ----- contract: episode -----------------------------------------------------------------------

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        """Start ``task`` on ``layout``. The scene is deterministic per layout: ``seed`` changes nothing."""
        name = task.name if isinstance(task, TaskSpec) else str(task)
        if name not in TASKS_BY_NAME:
            raise UnknownTaskError(
                f"the {EMBODIMENT} embodiment has no task {name!r}; pick one of: {', '.join(TASKS_BY_NAME)}"
            )
        self._task = TASKS_BY_NAME[name]
        self._layout = make_layout(int(layout))
        self._place(self._layout)
        self._step = 0
        self._reached = []
        self._update_progress()
        return self.observe(render=True)

    def observe(self, render: bool = True) -> Observation:
        self._require_task()
        state = RobotState({ARM: ArmState(self.data.qpos[self._qadr].copy(), self._gripper, self.ee_pose())})
        images = {CAMERA: self.render()} if render and self._render_enabled else {}
        return Observation(step=self._step, state=state, images=images)

    def joint_state(self) -> dict[str, np.ndarray]:
        return {ARM: self.data.qpos[self._qadr].copy()}

    # ----- contract: control -------------------------------------------------------------------------

    def solve_ik(self, targets: Mapping[str, np.ndarray], seed_q: Mapping[str, np.ndarray]) -> dict[str, IKResult]:
        return {
            arm: self.chain.solve(np.asarray(target, float), np.asarray(seed_q[arm], float),
                                  iterations=self._ik_iterations)
            for arm, target in targets.items()
        }

    def apply(self, joint_targets: Mapping[str, np.ndarray], grippers: Mapping[str, float]) -> None:
        self._require_task()
        self.data.ctrl[self._arm_act] = np.asarray(joint_targets[ARM], dtype=float)
        self._set_gripper(float(grippers[ARM]))
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        # mj_step leaves body poses at the state before the last integration; refresh them so the
        # observation, the predicates and the camera all see the state the step ended in.
        mujoco.mj_forward(self.model, self.data)
        self._step += 1
        self._update_progress()

    def calibration(self) -> dict[str, CameraCalibration]:
        cid = self._camera
        f = 0.5 * self._height / math.tan(0.5 * math.radians(float(self.model.cam_fovy[cid])))
        K = np.array([[f, 0.0, 0.5 * self._width], [0.0, f, 0.5 * self._height], [0.0, 0.0, 1.0]])
        # MuJoCo's camera frame is already the OpenGL one (+X right, +Y up, looking along -Z).
        T = np.eye(4)
        T[:3, :3] = self.data.cam_xmat[cid].reshape(3, 3)
        T[:3, 3] = self.data.cam_xpos[cid]
        return {CAMERA: CameraCalibration(CAMERA, K, T, self._width, self._height)}

    # ----- contract: privileged ----------------------------------------------------------------------

    def progress(self) -> Progress:
        task = self._require_task()
        score = max((s.score for s in task.stages if s.name in self._reached), default=0.0)
        return Progress(score=float(score), stages=tuple(self._reached),
                        success=task.stages[-1].name in self._reached)

    def expert(self) -> Any:
        from .expert import PlaceCubeExpert

        self._require_task()
        return PlaceCubeExpert(self)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ----- privileged helpers (the expert, predicates and tests; never the model) -----------------

    @property
    def step(self) -> int:
        return self._step

    @property
    def layout(self) -> Layout:
        if self._layout is None:
            raise RuntimeError(f"call reset(task, layout, seed) before using the {EMBODIMENT} embodiment")
        return self._layout

    @property
    def gripper_command(self) -> float:
        return self._gripper

    def ee_pose(self) -> np.ndarray:
        """The grip point's world pose ``[x, y, z, qw, qx, qy, qz]``."""
        return np.r_[self.data.xpos[self._tcp], self.data.xquat[self._tcp]].copy()

    def cube_position(self) -> np.ndarray:
        return self.data.xpos[self._cube_body].copy()

    def pad_position(self) -> np.ndarray:
        return self.data.xpos[self._pad_body].copy()

    def fingers_touching_cube(self) -> int:
        """How many fingers are in contact with the cube (0, 1 or 2)."""
        touching = set()
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            pair = {int(c.geom1), int(c.geom2)}
            if self._cube_geom in pair:
                touching |= pair & self._finger_geoms
        return len(touching)

    def render(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = _new_renderer(self.model, self._height, self._width)
        self._renderer.update_scene(self.data, camera=self._camera)
        # Shadows cost most of a software-rendered frame and tell a VLM nothing here.
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        return self._renderer.render().copy()

    # ----- internals -------------------------------------------------------------------------------

    def _require_task(self) -> TaskSpec:
        if self._task is None:
            raise RuntimeError(f"call reset(task, layout, seed) before using the {EMBODIMENT} embodiment")
        return self._task

    def _set_gripper(self, g: float) -> None:
        self._gripper = min(1.0, max(0.0, g))
        self.data.ctrl[self._finger_act] = self._gripper * FINGER_TRAVEL_M

    def _place(self, lay: Layout) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = HOME_Q
        d.ctrl[self._arm_act] = HOME_Q
        d.qpos[self._finger_qadr] = FINGER_TRAVEL_M
        self._set_gripper(1.0)
        yaw = lay.cube_yaw
        d.qpos[self._cube_qadr : self._cube_qadr + 7] = [
            lay.cube_xy[0], lay.cube_xy[1], CUBE_HALF_M, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)
        ]
        m.body_pos[self._pad_body] = [lay.pad_xy[0], lay.pad_xy[1], 0.0005]
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=SETTLE_STEPS * SUBSTEPS)
        mujoco.mj_forward(m, d)

    # Stage predicates, in task order. Transition mode: a stage counts once its predicate holds
    # after the stage before it was reached, so a cube dropped on the pad without being lifted
    # first is not "placed".

    def _reach(self) -> bool:
        d = self.ee_pose()[:3] - self.cube_position()
        return self._gripper >= 0.5 and float(np.hypot(d[0], d[1])) <= 0.02 and abs(float(d[2])) <= 0.025

    def _grasp(self) -> bool:
        return self._gripper < 0.5 and self.fingers_touching_cube() == 2

    def _lift(self) -> bool:
        return self._grasp() and float(self.cube_position()[2]) >= CUBE_HALF_M + 0.04

    def _place_done(self) -> bool:
        cube, pad = self.cube_position(), self.pad_position()
        on_pad = float(np.hypot(*(cube[:2] - pad[:2]))) <= PLACE_TOLERANCE_M
        resting = float(cube[2]) <= CUBE_HALF_M + 0.005
        return on_pad and resting and self.fingers_touching_cube() == 0

    def _update_progress(self) -> None:
        task = self._require_task()
        predicates = self._predicates[task.name]
        while len(self._reached) < len(task.stages) and predicates[len(self._reached)]():
            self._reached.append(task.stages[len(self._reached)].name)


def _new_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    global _EXIT_HOOK
    renderer = mujoco.Renderer(model, height, width)
    if not _EXIT_HOOK:
        # Registered after the first renderer, so after mujoco's EGL module registered its own
        # shutdown: exit hooks run last-in first-out, so ours closes the renderers first.
        atexit.register(_close_live)
        _EXIT_HOOK = True
    return renderer
