"""The ``bimanual`` embodiment: two ViperX 300s arms in MuJoCo, three cameras, eight tasks.

Control runs at 25 Hz: one ``apply`` moves the position-actuator set-points from the previous joint
targets to the new ones over 20 substeps of 2 ms, with velocity feed-forward, so an arm reaches each
per-step target within its control step (``ServoTuning``). The controlled frame of each arm is
link 6 (``gripper_link``). Cameras render only when an observation asks for images, with MSAA
and shadows off (about 9 ms per 640x480 view).
"""

from __future__ import annotations

import atexit
import math
import weakref
from collections.abc import Mapping

import mujoco
import numpy as np

from roboicl_core.kinematics import KinematicChain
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

from . import scene
from .predicates import stage_predicates
from .suite import ARM_BASE_X, ARM_BASE_Y, SCENES, Layout
from .suite import layout as make_layout
from .tasks import TASKS, TASKS_BY_NAME
from .world import CLOSING_AXIS, FINGERTIP_DEPTH, POINTING_AXIS, TABLE_Z, World

CONTROL_HZ = 25.0
SUBSTEPS = 20  # 20 x 2 ms = one 40 ms control step

#: Start pose of both arms (mirror images): link 6 at (∓0.22, 0.50, 0.24), gripper pointing down.
HOME_Q = np.array([0.0, -0.2778, 0.6971, 0.0, 1.1515, 0.0])
#: Simulated time before step 0 so the arms sag onto their actuators and objects settle.
SETTLE_S = 0.2
IK_ITERATIONS = 20  # at most; the solver stops at its tolerance
#: Natural frequency of every arm servo (rad/s): gym-aloha's wrist gains (kp 10/50/20, no damping)
#: let the wrist lag and ring for several steps; about 8 rad of phase per control step settles it.
SERVO_OMEGA = 60.0
SERVO_DAMPING_RATIO = 1.0

#: Workspace box of each arm's link 6 (a safety limit; what an arm reaches is smaller, see REACH_*).
WORKSPACE_LOW = (-0.60, 0.22, 0.0)
WORKSPACE_HIGH = (0.60, 0.98, 0.60)
#: How far across the middle of the table link 6 reaches with the gripper pointing straight down
#: (the start orientation), at the low and high end of REACH_HEIGHTS: the left arm up to +x, the
#: right arm down to -x (tests/test_request_text.py walks the IK there in 5 mm steps, as the
#: executor would).
REACH_HEIGHTS = (0.15, 0.30)
REACH_ACROSS_M = (0.12, 0.08)
_AXES = "xyz"

DESCRIPTION = (
    "Two 6-DoF ViperX 300s arms with parallel grippers face each other across a table (RoboDojo-"
    f"like). World frame: x points from the left arm's base (x={-ARM_BASE_X:g}, y={ARM_BASE_Y:g}) to the right "
    f"arm's base (x=+{ARM_BASE_X:g}, y={ARM_BASE_Y:g}), y points away from the head camera across the table, "
    f"z up; the table top is z={TABLE_Z:g}. Each action row holds, per arm (left then right), a world-frame "
    "translation increment of link 6 (metres), a world-frame rotation-vector increment (radians) and an "
    "absolute gripper target (1 open, 0 closed). "
    f"Each gripper points along link 6's local +{_AXES[POINTING_AXIS]} axis (column {POINTING_AXIS + 1} of the "
    "rotation matrix of its ee_pose quaternion) and its fingers close along link 6's local "
    f"{_AXES[CLOSING_AXIS]} axis (column {CLOSING_AXIS + 1}); at the start both grippers point straight down "
    "(world -z) and their fingers close along world y. "
    f"The fingertips are {FINGERTIP_DEPTH:g} m from link 6 along the pointing axis: with the gripper "
    f"pointing down they touch the table when link 6 is at z={TABLE_Z + FINGERTIP_DEPTH:g}, and a lower "
    "link-6 target drives them into it (the workspace box bounds link 6, not the fingertips). "
    f"With the gripper pointing down, the left arm's link 6 reaches across the middle of the table up "
    f"to x=+{REACH_ACROSS_M[0]:g} at z={REACH_HEIGHTS[0]:g} and x=+{REACH_ACROSS_M[1]:g} at "
    f"z={REACH_HEIGHTS[1]:g}, the right arm's down to x=-{REACH_ACROSS_M[0]:g} and x=-{REACH_ACROSS_M[1]:g}; "
    f"a target farther across is out of reach although the box spans x {WORKSPACE_LOW[0]:g}..{WORKSPACE_HIGH[0]:g}. "
    "Cameras: left wrist | head | right wrist."
)

SPEC = EmbodimentSpec(
    name="bimanual",
    description=DESCRIPTION,
    arms=tuple(
        ArmSpec(arm, scene.joint_names(arm), controlled_frame=scene.link6(arm), state_prefix=f"{arm}_")
        for arm in scene.ARMS
    ),
    cameras=(
        CameraSpec("left_wrist", scene.IMAGE_WIDTH, scene.IMAGE_HEIGHT, role="left wrist"),
        CameraSpec("head", scene.IMAGE_WIDTH, scene.IMAGE_HEIGHT, role="head"),
        CameraSpec("right_wrist", scene.IMAGE_WIDTH, scene.IMAGE_HEIGHT, role="right wrist"),
    ),
    control_hz=CONTROL_HZ,
    # Executable per-step bounds (benchmarks/bench_bounds.py): rotation about world x costs a 6-DoF
    # ViperX up to 1.1 rad of joint motion per rad at home, so 0.15 rad rows would meet the 0.15 rad
    # continuity guard; near its base a 3 cm row costs the shoulder 0.153 rad. 2.5 cm / 0.12 rad run.
    max_translation_m=0.025,
    max_rotation_rad=0.12,
    head_camera="head",
    workspace_low=WORKSPACE_LOW,
    workspace_high=WORKSPACE_HIGH,
)


#: Live embodiments, closed at interpreter exit: an EGL renderer left to ``__del__`` during
#: teardown prints "Exception ignored in Renderer.__del__ ... EGLError".
_LIVE: weakref.WeakSet[BimanualEmbodiment] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_live() -> None:
    for emb in list(_LIVE):
        emb.close()


def _new_renderer(model: mujoco.MjModel) -> mujoco.Renderer:
    global _EXIT_HOOK
    renderer = mujoco.Renderer(model, scene.IMAGE_HEIGHT, scene.IMAGE_WIDTH)
    if not _EXIT_HOOK:
        # Registered after the first renderer, so after mujoco's EGL module registered its own
        # shutdown: exit hooks run last-in first-out, so ours closes the renderers first.
        atexit.register(_close_live)
        _EXIT_HOOK = True
    return renderer


class UnknownTaskError(LookupError):
    """A task this embodiment does not provide."""


class _Scene:
    """One compiled task scene: model, data, kinematic chains, actuator and joint addresses."""

    def __init__(self, task: str):
        self.task = task
        self.objects = SCENES[task].objects
        self.model = scene.compile_scene(self.objects)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.qadr = {a: np.array([m.joint(j).qposadr[0] for j in scene.joint_names(a)]) for a in scene.ARMS}
        by_joint = {m.joint(int(m.actuator_trnid[i, 0])).name: i for i in range(m.nu)}
        self.arm_act = {a: np.array([by_joint[j] for j in scene.joint_names(a)]) for a in scene.ARMS}
        self.finger_act = {
            a: (by_joint[f"{scene.arm_prefix(a)}/left_finger"], by_joint[f"{scene.arm_prefix(a)}/right_finger"])
            for a in scene.ARMS
        }
        self.finger_qadr = {
            a: (m.joint(f"{scene.arm_prefix(a)}/left_finger").qposadr[0],
                m.joint(f"{scene.arm_prefix(a)}/right_finger").qposadr[0])
            for a in scene.ARMS
        }
        self.link6 = {a: m.body(scene.link6(a)).id for a in scene.ARMS}
        self.chains = {
            a: KinematicChain.from_mujoco(m, root_body=scene.arm_prefix(a), tip_body=scene.link6(a),
                                          joint_names=scene.joint_names(a))
            for a in scene.ARMS
        }
        self.world = World(m, self.data, self.objects)
        self.renderer: mujoco.Renderer | None = None
        self.lead = {a: np.zeros(len(scene.joint_names(a))) for a in scene.ARMS}
        self._tune_servos()

    def _tune_servos(self) -> None:
        """Critically damped arm servos of natural frequency ``SERVO_OMEGA`` at the home posture.

        kp = I·ω², kv = 2ζ·I·ω with I the joint's effective inertia (1 / diag(M⁻¹)) at home; a joint
        keeps gym-aloha's kp when that is stiffer (less gravity sag). ``lead`` = kv/kp turns a
        velocity feed-forward into a set-point offset, since a MuJoCo position servo has no velocity
        input: kp·(q_d + lead·v_d − q) − kv·q̇ = kp·(q_d − q) + kv·(v_d − q̇).
        """
        m, d = self.model, mujoco.MjData(self.model)
        for a in scene.ARMS:
            d.qpos[self.qadr[a]] = HOME_Q
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, M, d.qM)
        Minv = np.linalg.inv(M)
        for a in scene.ARMS:
            dofs = [int(m.jnt_dofadr[m.joint(j).id]) for j in scene.joint_names(a)]
            inertia = 1.0 / np.diag(Minv)[dofs]
            # gym-aloha models 30-60 N·m of dry friction per arm joint, which a plain P servo can only
            # overcome with an error of friction/kp (0.06 rad on the waist, more than 1 rad on the
            # wrist): a real servo's integral term removes that dead band, so the model leaves it out.
            m.dof_frictionloss[dofs] = 0.0
            for k, act in enumerate(self.arm_act[a]):
                kp = max(float(m.actuator_gainprm[act, 0]), inertia[k] * SERVO_OMEGA**2)
                kv = 2.0 * SERVO_DAMPING_RATIO * np.sqrt(kp * inertia[k])
                m.actuator_gainprm[act, 0] = kp
                m.actuator_biasprm[act, 1] = -kp
                m.actuator_biasprm[act, 2] = -kv
                self.lead[a][k] = kv / kp

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


class BimanualEmbodiment:
    """Two ViperX 300s arms on a table; see ``SPEC`` for the action layout and cameras.

    Options:
        render: false: observations without camera images (state only)
        ik_iterations: most damped-least-squares iterations per control step (stops at 0.1 mm / 1 mrad)
    """

    spec = SPEC

    def __init__(self, render: bool = True, ik_iterations: int = IK_ITERATIONS) -> None:
        if isinstance(ik_iterations, bool) or not isinstance(ik_iterations, int) or ik_iterations < 1:
            raise ValueError(f"ik_iterations={ik_iterations!r} is not valid; use an integer >= 1 (default 20)")
        self._render_enabled = bool(render)
        self._ik_iterations = ik_iterations
        self._scene: _Scene | None = None
        self._task: TaskSpec | None = None
        self._layout: Layout | None = None
        self._step = 0
        self._grippers = {a: 1.0 for a in scene.ARMS}
        self._joint_goal = {a: HOME_Q.copy() for a in scene.ARMS}
        self._predicates: list = []
        self._reached: list[int] = []  # stage indices, in the order they were first reached
        self._reached_step: dict[int, int] = {}
        _LIVE.add(self)

    # ---------------------------------------------------------------------------------------------
    # Contract
    # ---------------------------------------------------------------------------------------------

    def reset(self, task: TaskSpec, layout: int, seed: int) -> Observation:
        """Start ``task`` on layout ``layout``. The simulation is deterministic: ``seed`` changes nothing."""
        name = task.name if isinstance(task, TaskSpec) else str(task)
        if name not in TASKS_BY_NAME:
            raise UnknownTaskError(
                f"the bimanual embodiment has no task {name!r}; pick one of: "
                f"{', '.join(sorted(TASKS_BY_NAME))}"
            )
        if self._scene is None or self._scene.task != name:
            if self._scene is not None:
                self._scene.close()
            self._scene = _Scene(name)
        self._task = TASKS_BY_NAME[name]
        self._layout = make_layout(name, int(layout))
        self._place(self._layout)
        self._step = 0
        self._predicates = stage_predicates(self._scene.world, self._layout)
        self._reached, self._reached_step = [], {}
        self._update_progress()
        return self.observe(render=True)

    def observe(self, render: bool = True) -> Observation:
        sc = self._require_scene()
        images = self._render_all() if render and self._render_enabled else {}
        return Observation(step=self._step, state=self._robot_state(sc), images=images)

    def joint_state(self) -> dict[str, np.ndarray]:
        sc = self._require_scene()
        return {a: sc.data.qpos[sc.qadr[a]].copy() for a in scene.ARMS}

    def solve_ik(self, targets: Mapping[str, np.ndarray], seed_q: Mapping[str, np.ndarray]) -> dict[str, IKResult]:
        sc = self._require_scene()
        return {
            arm: sc.chains[arm].solve(np.asarray(target, float), np.asarray(seed_q[arm], float),
                                      iterations=self._ik_iterations)
            for arm, target in targets.items()
        }

    def apply(self, joint_targets: Mapping[str, np.ndarray], grippers: Mapping[str, float]) -> None:
        sc = self._require_scene()
        for arm, g in grippers.items():
            self._set_gripper(sc, arm, float(g))
        ramps = []
        for arm, q in joint_targets.items():
            goal = np.asarray(q, float)
            start = self._joint_goal[arm]
            lead = sc.lead[arm] * (goal - start) * (CONTROL_HZ)
            ramps.append((sc.arm_act[arm], start, goal - start, lead))
            self._joint_goal[arm] = goal.copy()
        data, model = sc.data, sc.model
        for i in range(1, SUBSTEPS + 1):
            f = i / SUBSTEPS
            for act, start, delta, lead in ramps:
                data.ctrl[act] = start + f * delta + lead
            mujoco.mj_step(model, data)
        for act, start, delta, _lead in ramps:
            data.ctrl[act] = start + delta  # at rest on the target until the next step
        self._step += 1
        self._update_progress()

    def calibration(self) -> dict[str, CameraCalibration]:
        sc = self._scene or _Scene(TASKS[0].name)
        if self._scene is None:
            self._scene = sc
            self._home(sc)
        return {"head": camera_calibration(sc.model, sc.data, "head", scene.IMAGE_WIDTH, scene.IMAGE_HEIGHT)}

    def progress(self) -> Progress:
        task = self._require_task()
        reached = sorted(self._reached)
        score = max((task.stages[i].score for i in reached), default=0.0)
        last = len(task.stages) - 1
        return Progress(score=float(score), stages=tuple(task.stages[i].name for i in reached),
                        success=last in self._reached_step)

    def expert(self):
        from .expert import expert_for

        self._require_task()
        return expert_for(self)

    def close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    # ---------------------------------------------------------------------------------------------
    # Privileged helpers (experts, tests, benchmarks; never the model)
    # ---------------------------------------------------------------------------------------------

    @property
    def world(self) -> World:
        return self._require_scene().world

    @property
    def layout(self) -> Layout:
        if self._layout is None:
            raise RuntimeError("call reset(task, layout, seed) first")
        return self._layout

    @property
    def task(self) -> TaskSpec:
        return self._require_task()

    @property
    def step(self) -> int:
        return self._step

    @property
    def gripper_commands(self) -> dict[str, float]:
        return dict(self._grippers)

    def stage_history(self) -> list[tuple[str, int]]:
        """(stage name, step first reached) in the order the stages were reached."""
        task = self._require_task()
        return [(task.stages[i].name, self._reached_step[i]) for i in self._reached]

    def render(self, camera: str) -> np.ndarray:
        sc = self._require_scene()
        if sc.renderer is None:
            sc.renderer = _new_renderer(sc.model)
        r = sc.renderer
        r.update_scene(sc.data, camera=camera)
        # Shadows cost two thirds of the render time and add nothing a VLM needs.
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        return r.render().copy()

    # ---------------------------------------------------------------------------------------------

    def _require_scene(self) -> _Scene:
        if self._scene is None:
            raise RuntimeError("call reset(task, layout, seed) before using the bimanual embodiment")
        return self._scene

    def _require_task(self) -> TaskSpec:
        if self._task is None:
            raise RuntimeError("call reset(task, layout, seed) before using the bimanual embodiment")
        return self._task

    def _render_all(self) -> dict[str, np.ndarray]:
        return {c.name: self.render(c.name) for c in self.spec.cameras}

    def _robot_state(self, sc: _Scene) -> RobotState:
        arms = {}
        for a in scene.ARMS:
            b = sc.link6[a]
            arms[a] = ArmState(
                joints=sc.data.qpos[sc.qadr[a]].copy(),
                gripper=float(self._grippers[a]),
                ee_pose=np.concatenate((sc.data.xpos[b], sc.data.xquat[b])),
            )
        return RobotState(arms=arms)

    def _set_gripper(self, sc: _Scene, arm: str, g: float) -> None:
        g = min(1.0, max(0.0, g))
        self._grippers[arm] = g
        lo, hi = scene.FINGER_RANGE
        target = lo + g * (hi - lo)
        left, right = sc.finger_act[arm]
        sc.data.ctrl[left] = target
        sc.data.ctrl[right] = -target

    def _home(self, sc: _Scene) -> None:
        mujoco.mj_resetData(sc.model, sc.data)
        for a in scene.ARMS:
            sc.data.qpos[sc.qadr[a]] = HOME_Q
            sc.data.ctrl[sc.arm_act[a]] = HOME_Q
            self._joint_goal[a] = HOME_Q.copy()
            lq, rq = sc.finger_qadr[a]
            sc.data.qpos[lq], sc.data.qpos[rq] = scene.FINGER_RANGE[1], -scene.FINGER_RANGE[1]
            self._set_gripper(sc, a, 1.0)
        mujoco.mj_forward(sc.model, sc.data)

    def _place(self, lay: Layout) -> None:
        sc = self._require_scene()
        m, d = sc.model, sc.data
        self._home(sc)
        for obj in sc.objects:
            x, y, yaw = lay.poses[obj.name]
            bid = m.body(obj.name).id
            quat = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            if obj.fixed:
                m.body_pos[bid] = [x, y, obj.rest_height]
                m.body_quat[bid] = quat
            else:
                adr = m.jnt_qposadr[m.body_jntadr[bid]]
                d.qpos[adr : adr + 7] = [x, y, obj.rest_height, *quat]
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=int(round(SETTLE_S / m.opt.timestep)))
        sc.world.invalidate()

    def _update_progress(self) -> None:
        # Transition mode: a stage counts once its predicate holds after the stage before it was
        # reached (several may be reached in one step), so a memory task's last stage cannot be
        # credited before the state it depends on existed.
        w = self._scene.world
        lay = self._layout
        while len(self._reached) < len(self._predicates):
            i = len(self._reached)
            if not self._predicates[i](w, lay):
                break
            self._reached_step[i] = self._step
            self._reached.append(i)


def camera_calibration(model: mujoco.MjModel, data: mujoco.MjData, camera: str,
                       width: int, height: int) -> CameraCalibration:
    """Pinhole K from the camera's vertical field of view; camera-to-world in OpenGL axes.

    MuJoCo's camera frame already is the OpenGL one (+X right, +Y up, looking along -Z), so the
    extrinsic is the camera's world pose as MuJoCo computes it.
    """
    cid = model.camera(camera).id
    fovy = math.radians(float(model.cam_fovy[cid]))
    f = 0.5 * height / math.tan(0.5 * fovy)
    K = np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cid].reshape(3, 3)
    T[:3, 3] = data.cam_xpos[cid]
    return CameraCalibration(camera=camera, intrinsics=K, camera_to_world=T, width=width, height=height)
