"""The robosuite 1.5.2 Franka Panda as a RoboICL embodiment.

Control: robosuite's absolute JOINT_POSITION controller at 25 Hz (20 physics substeps of 2 ms) with
a ramped set-point and velocity feed-forward (``controller.py``), fed by our damped-least-squares IK
on the grip point. At the published bounds the mean EE tracking residual is 2-8 mm against 9-11 mm
for robosuite's stock controller (benchmarks/bench_bounds.py).

One robosuite environment is alive at a time (the current task's); episodes of that task reuse it
with soft resets (robosuite's part takes about 2 ms; settling and the two step-0 renders
most of the 0.1-0.25 s), a task switch rebuilds it (1.5-2.5 s on 2 shared cores).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from roboicl_core.geometry import quat_normalize
from roboicl_core.types import (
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

from . import controller
from . import scene as sc
from .stages import StageTracker
from .tasks import FrankaTask, franka_task

log = logging.getLogger("roboicl.franka")

ARM = "arm"
CONTROL_HZ = 25.0
SETTLE_STEPS = 8
"""Control steps run after each reset, before step 0, so that dropped objects come to rest."""
FRAME_CHECK_ATTEMPTS = 3
_MODEL_XML_ATTR = "_roboicl_model_xml"

#: Workspace box of the grip point (a safety limit; the tasks' texts say where the arm reaches).
WORKSPACE_LOW = (-0.45, -0.55, 0.80)
WORKSPACE_HIGH = (0.45, 0.55, 1.45)

#: The gripper's axes as columns of the grip frame's rotation matrix (robosuite's eef body): it
#: points along local z and its fingers slide along local x.
POINTING_AXIS = 2
CLOSING_AXIS = 0
#: How far the finger meshes reach past the grip point along the pointing axis.
FINGERTIP_BEYOND_GRIP_M = 0.009
_AXES = "xyz"

DESCRIPTION = (
    "A single 7-joint Franka Emika Panda arm with a two-finger parallel gripper, mounted at the edge "
    "of a table and facing across it. World frame: +x points away from the robot base across the "
    "table, +y to the robot's left, +z up; metres. The controlled point is the grip point midway "
    f"between the fingertips. The gripper points along the grip frame's local +{_AXES[POINTING_AXIS]} axis "
    f"(column {POINTING_AXIS + 1} of the rotation matrix of the ee_pose quaternion) and the fingers close "
    f"along its local {_AXES[CLOSING_AXIS]} axis (column {CLOSING_AXIS + 1}); at the start the gripper "
    "points straight down and the fingers close along world y. The fingertips reach "
    f"{FINGERTIP_BEYOND_GRIP_M:g} m past the grip point along the pointing axis, so with the gripper "
    "pointing down they touch a surface when the grip point is that high above it (the workspace box "
    f"bounds the grip point and its floor, z = {WORKSPACE_LOW[2]:.2f}, is no higher than any table, so it does "
    "not keep the fingers out of the table). "
    "Two cameras, in image order: the wrist camera on the hand, looking along the "
    "gripper at what is between the fingers, and a fixed third-person camera overlooking the robot "
    "and the workspace. Gripper 1 = open, 0 = closed."
)

#: Per-step bounds this arm executes from its start posture with rows reversing direction between
#: calls (benchmarks/bench_bounds.py): robosuite's Panda is torque-limited (80 / 12 N·m with its
#: rotor armature) to about the real arm's joint accelerations, and rotation about world x costs the
#: forearm-roll joint 2.6 rad per rad at home, so 0.03 m / 0.15 rad would outrun the 0.15 rad guard.
MAX_TRANSLATION_M = 0.01
MAX_ROTATION_RAD = 0.015



def franka_spec(width: int = 640, height: int = 480) -> EmbodimentSpec:
    return EmbodimentSpec(
        name="franka",
        description=DESCRIPTION,
        arms=(ArmSpec(ARM, sc.JOINT_NAMES, controlled_frame=sc.CONTROLLED_BODY, state_prefix=""),),
        cameras=(
            CameraSpec(sc.WRIST_CAMERA, width, height, role="wrist"),
            CameraSpec(sc.THIRD_PERSON_CAMERA, width, height, role="third-person"),
        ),
        control_hz=CONTROL_HZ,
        max_translation_m=MAX_TRANSLATION_M,
        max_rotation_rad=MAX_ROTATION_RAD,
        head_camera=sc.THIRD_PERSON_CAMERA,
        workspace_low=WORKSPACE_LOW,
        workspace_high=WORKSPACE_HIGH,
    )


def layout_seed(layout: int, seed: int) -> np.random.SeedSequence:
    """The entropy that fixes one layout: the same (layout, seed) always gives the same scene."""
    return np.random.SeedSequence([int(seed) % 2**32, int(layout) % 2**32, 0xF7A4])


class FrankaEmbodiment:
    """robosuite Panda: ``reset`` / ``observe`` / ``solve_ik`` / ``apply`` plus privileged extras.

    Options:
        width: per-camera render width in pixels; the core joins the two views into one mosaic
        height: per-camera render height in pixels
        kp: joint-position gain (robosuite's usual 300 lags 17/12/8 mm after 1/2/3 steps)
        damping_ratio: joint-position controller damping ratio
        ik_iterations: most damped-least-squares iterations per control step (stops at 0.1 mm / 1 mrad)
        settle_steps: control steps after each reset so that dropped objects come to rest
        parallel_views: the second camera on its own thread and GL context (37-41 ms for both views, not ~50;
            +0.7 s a build, +250 MB); null: when the episode has two cores to itself
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        kp: float = 1000.0,
        damping_ratio: float = 1.0,
        ik_iterations: int = 20,
        settle_steps: int = SETTLE_STEPS,
        parallel_views: bool | None = None,
    ) -> None:
        if parallel_views not in (None, True, False):
            raise ValueError(f"embodiment.parallel_views={parallel_views!r} is not valid; use true, false or null "
                             "(null: on when the episode has two cores to itself)")
        if width < 16 or height < 16:
            raise ValueError("embodiment.width and embodiment.height must be at least 16 pixels")
        if kp <= 0 or damping_ratio <= 0:
            raise ValueError("embodiment.kp and embodiment.damping_ratio must be positive")
        self.width, self.height = int(width), int(height)
        self.kp, self.damping_ratio = float(kp), float(damping_ratio)
        self.ik_iterations = int(ik_iterations)
        self.settle_steps = int(settle_steps)
        self.parallel_views = parallel_views
        """Render the second camera on a thread of its own (scene module docstring); ``None``: when
        ``roboicl_core.cpus`` gives this episode at least two cores, so that it takes none from another."""
        self.spec = franka_spec(self.width, self.height)
        self.env: Any = None
        self.task: FrankaTask | None = None
        self.chain: Any = None
        self.tracker: StageTracker | None = None
        self.step = 0
        self.layout: int | None = None
        self.seed: int | None = None
        self._gripper_cmd = 1.0
        self._kinematics_lag = False
        self._frames_checked = False
        self._qadr: np.ndarray | None = None
        self._ee_body = -1
        self.builds = 0

    # ---------------------------------------------------------------------------------------------
    # Environment lifecycle
    # ---------------------------------------------------------------------------------------------

    def _build(self, task: FrankaTask) -> None:
        self._release()
        from roboicl_core.cpus import cpus_per_episode

        parallel = cpus_per_episode() >= 2 if self.parallel_views is None else self.parallel_views
        self.env = sc.build_env(
            task.scene, kp=self.kp, damping_ratio=self.damping_ratio, control_hz=CONTROL_HZ,
            width=self.width, height=self.height, parallel_views=parallel,
        )
        self.builds += 1
        self.task = task
        self._frames_checked = False
        model = self.env.sim.model
        self._qadr = np.array([model.get_joint_qpos_addr(j) for j in sc.JOINT_NAMES], dtype=int)
        self._ee_body = model.body_name2id(sc.CONTROLLED_BODY)
        from roboicl_core.kinematics import KinematicChain

        # The base pose differs between scenes (PickPlace moves the robot), so one chain per scene.
        self.chain = KinematicChain.from_mujoco(
            model._model, sc.ROBOT_ROOT_BODY, sc.CONTROLLED_BODY, joint_names=sc.JOINT_NAMES
        )
        # The 7-joint arm is redundant: IK leans towards robosuite's home posture in the null space.
        self._posture = np.asarray(self.env.robots[0].init_qpos, dtype=float)

    def _release(self) -> None:
        if self.env is not None:
            sc.release(self.env)
        self.env = None
        self.task = None
        self.chain = None

    def close(self) -> None:
        self._release()

    def __del__(self) -> None:  # a forgotten close() must still free the GL context safely
        try:
            self._release()
        except Exception:
            pass

    def _require_env(self) -> Any:
        if self.env is None:
            raise RuntimeError("call reset(task, layout, seed) before using the franka embodiment")
        return self.env

    # ---------------------------------------------------------------------------------------------
    # Episodes
    # ---------------------------------------------------------------------------------------------

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        ftask = franka_task(task.name)
        if self.task is None or self.task.scene != ftask.scene:
            self._build(ftask)
        self.task = ftask
        self.tracker = StageTracker(task)
        for attempt in range(1, FRAME_CHECK_ATTEMPTS + 1):
            self._soft_reset(layout, seed)
            if self._frames_checked:
                return self.observe(render=True)
            images = self._render_all()
            problems = {c: p for c, p in ((c, sc.frame_problem(img)) for c, img in images.items()) if p}
            if not problems:
                self._frames_checked = True
                return self._observation(images)
            log.warning("robosuite rendered unusable first frames %s (attempt %d of %d); rebuilding",
                        problems, attempt, FRAME_CHECK_ATTEMPTS)
            self._build(ftask)
        raise RuntimeError(
            f"robosuite rendered unusable camera frames {FRAME_CHECK_ATTEMPTS} times in a row; check the "
            "OpenGL setup (MUJOCO_GL=egl with libegl1/libgl1-mesa-dri installed, or MUJOCO_GL=osmesa)"
        )

    def _soft_reset(self, layout: int, seed: int) -> None:
        env = self.env
        # robosuite's samplers and robot noise hold references to env.rng: reseed it in place.
        env.rng.bit_generator.state = np.random.default_rng(layout_seed(layout, seed)).bit_generator.state
        env.reset()
        controller.install(env, CONTROL_HZ)  # robosuite rebuilt its controllers
        self.layout, self.seed = int(layout), int(seed)
        self._gripper_cmd = 1.0
        hold = self.joint_state()[ARM]
        for _ in range(self.settle_steps):
            env.step(np.r_[hold, self._gripper_action(1.0)])
        self._kinematics_lag = self.settle_steps > 0  # robosuite's reset ends on a forward pass
        self.step = 0
        self.tracker.reset()
        self.tracker.update(env)

    # ---------------------------------------------------------------------------------------------
    # Observation
    # ---------------------------------------------------------------------------------------------

    def joint_state(self) -> dict[str, np.ndarray]:
        env = self._require_env()
        return {ARM: np.array(env.sim.data.qpos[self._qadr], dtype=float)}

    def ee_pose(self) -> np.ndarray:
        """World pose ``[x, y, z, qw, qx, qy, qz]`` of the grip point."""
        data = self._require_env().sim.data
        return np.r_[np.array(data.xpos[self._ee_body]), quat_normalize(data.xquat[self._ee_body])]

    def _render_all(self) -> dict[str, np.ndarray]:
        env = self._require_env()
        cameras = self.spec.cameras
        images = sc.render_views(env, [(c.name, c.width, c.height) for c in cameras])
        return {c.name: img for c, img in zip(cameras, images)}

    def _observation(self, images: Mapping[str, np.ndarray]) -> Observation:
        arm = ArmState(joints=self.joint_state()[ARM], gripper=float(self._gripper_cmd),
                       ee_pose=self.ee_pose())
        return Observation(step=self.step, state=RobotState({ARM: arm}), images=dict(images))

    def observe(self, render: bool = True) -> Observation:
        return self._observation(self._render_all() if render else {})

    def calibration(self) -> dict[str, CameraCalibration]:
        """Pinhole K (square pixels, centred) and camera-to-world (+X right, +Y up, −Z forward) per camera."""
        env = self._require_env()
        model, data = env.sim.model, env.sim.data
        out: dict[str, CameraCalibration] = {}
        for cam in self.spec.cameras:
            cid = model.camera_name2id(cam.name)
            f = 0.5 * cam.height / math.tan(math.radians(float(model.cam_fovy[cid])) / 2.0)
            K = np.array([[f, 0.0, cam.width / 2.0], [0.0, f, cam.height / 2.0], [0.0, 0.0, 1.0]])
            T = np.eye(4)
            # MuJoCo cameras already look down their −Z axis with +Y up: the OpenGL convention.
            T[:3, :3] = np.array(data.cam_xmat[cid]).reshape(3, 3)
            T[:3, 3] = np.array(data.cam_xpos[cid])
            out[cam.name] = CameraCalibration(cam.name, K, T, cam.width, cam.height)
        return out

    # ---------------------------------------------------------------------------------------------
    # Control
    # ---------------------------------------------------------------------------------------------

    def solve_ik(self, targets: Mapping[str, np.ndarray],
                 seed_q: Mapping[str, np.ndarray]) -> dict[str, IKResult]:
        self._require_env()
        if set(targets) != {ARM}:
            raise KeyError(f"the franka embodiment has one arm named {ARM!r}; got targets for {sorted(targets)}")
        seed = seed_q.get(ARM)
        if seed is None:
            seed = self.joint_state()[ARM]
        return {ARM: self.chain.solve(targets[ARM], seed, iterations=self.ik_iterations,
                                      posture=self._posture)}

    @staticmethod
    def _gripper_action(g: float) -> float:
        # robosuite: -1 opens, +1 closes (the Panda gripper follows the sign); ours: 1 open, 0 closed.
        return 1.0 - 2.0 * float(np.clip(g, 0.0, 1.0))

    def apply(self, joint_targets: Mapping[str, np.ndarray], grippers: Mapping[str, float]) -> None:
        env = self._require_env()
        q = np.asarray(joint_targets[ARM], dtype=float).reshape(-1)
        if q.shape != (len(sc.JOINT_NAMES),) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint target for {ARM!r} must be {len(sc.JOINT_NAMES)} finite numbers")
        g = float(np.clip(grippers.get(ARM, self._gripper_cmd), 0.0, 1.0))
        env.step(np.r_[q, self._gripper_action(g)])
        self._kinematics_lag = True
        self._gripper_cmd = g
        self.step += 1
        self.tracker.update(env)

    # ---------------------------------------------------------------------------------------------
    # Privileged extras
    # ---------------------------------------------------------------------------------------------

    def progress(self) -> Progress:
        if self.tracker is None:
            raise RuntimeError("call reset(task, layout, seed) before progress()")
        return self.tracker.update(self._require_env())

    def expert(self) -> Any:
        from .expert import make_expert

        if self.task is None:
            raise RuntimeError("call reset(task, layout, seed) before expert()")
        return make_expert(self.task.spec.name, self)

    def sim_state(self) -> np.ndarray:
        """The flattened MuJoCo state ``[time, qpos, qvel]`` (robosuite's ``get_state().flatten()``)
        whose kinematics the current observation shows; with ``sim_model`` what robomimic replays.

        robosuite's physics substep computes body poses before it integrates, so after a control
        step the poses and renders an observation reads (and robosuite's own observables) show the
        positions one 2 ms substep before ``qpos``. This state steps ``qpos`` back by that substep
        (``mj_integratePos`` by -timestep: the inverse of the Euler step robosuite's models use),
        so ``set_state_from_flattened`` and ``forward`` reproduce the observed grip point and
        frames; the joints an observation reports are those of the step's end.
        """
        import mujoco

        sim = self._require_env().sim
        model, data = sim.model._model, sim.data._data
        qpos, qvel, time = np.array(data.qpos, dtype=float), np.array(data.qvel, dtype=float), float(data.time)
        if self._kinematics_lag:
            mujoco.mj_integratePos(model, qpos, qvel, -model.opt.timestep)
            time -= model.opt.timestep
        return np.r_[time, qpos, qvel]

    def sim_model(self) -> str:
        """The MJCF the current scene's simulation was built from (robomimic's ``model_file``)."""
        env = self._require_env()
        xml = getattr(env, _MODEL_XML_ATTR, None)
        if xml is None:
            xml = env.model.get_xml()
            setattr(env, _MODEL_XML_ATTR, xml)
        return str(xml)

    def sim_env(self) -> dict[str, Any]:
        """robomimic's ``env_args`` for the current scene: the registered robosuite environment and
        what ``robosuite.make`` takes to build it; ``reset_from_xml_string(sim_model())`` then gives
        it this scene exactly (our third-person camera included, which the registered environment
        lacks, so ``camera_names`` lists only the wrist camera)."""
        if self.task is None:
            raise RuntimeError("call reset(task, layout, seed) before sim_env()")
        cameras = [c for c in self.spec.cameras if c.name != sc.THIRD_PERSON_CAMERA]
        kwargs = {**sc.make_kwargs(self.task.scene, control_hz=CONTROL_HZ),
                  "controller_configs": sc.world_delta_controller_config(),
                  "camera_names": [c.name for c in cameras], "camera_heights": [c.height for c in cameras],
                  "camera_widths": [c.width for c in cameras]}
        return {"env_name": self.task.scene.env_name, "type": 1, "env_kwargs": kwargs}

    def check_success(self) -> bool:
        """robosuite's own success test for the current scene (privileged)."""
        return bool(self._require_env()._check_success())


__all__ = ["ARM", "CONTROL_HZ", "FrankaEmbodiment", "franka_spec", "layout_seed"]
