"""The built-in ``franka`` plugin: robosuite 1.5.2 Panda, its tasks, cameras, stages and experts."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys

import numpy as np
import pytest

from roboicl_core import plugins
from roboicl_core.execution import Executor
from roboicl_core.horizon import horizon_for
from roboicl_core.types import TASK_CATEGORIES, ActionChunk, TaskSpec
from roboicl_franka import scene
from roboicl_franka.tasks import TASK_SPECS, TASKS
from tests.support import REPO

TASK_NAMES = ("lift", "stack", "pick_place_can", "nut_assembly_square", "door")


# --------------------------------------------------------------------------------------------------
# Without a simulator
# --------------------------------------------------------------------------------------------------


def test_plugin_module_does_not_import_the_simulator():
    code = (
        "import sys, roboicl_franka.plugin, roboicl_franka.tasks;"
        "print(sorted(m for m in ('robosuite', 'mujoco', 'pinocchio') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_plugin_registers_the_embodiment_and_five_tasks():
    reg = plugins.reload().registry
    assert reg.get("embodiment", "franka").__module__ == "roboicl_franka.plugin"
    tasks = {t.name: t for t in reg.tasks_for("franka")}
    assert set(tasks) == set(TASK_NAMES)
    assert reg.task("franka", "nut_assembly_square").category == "Precision"
    info = {p.name: p for p in plugins.manager().info()}
    assert info["franka"].builtin
    assert info["franka"].registers["embodiment"] == ["franka"]


@pytest.mark.parametrize("spec", TASK_SPECS, ids=lambda s: s.name)
def test_task_specs_are_complete(spec: TaskSpec):
    assert spec.embodiment == "franka"
    assert spec.category in TASK_CATEGORIES
    assert spec.instruction and spec.description
    scores = [s.score for s in spec.stages]
    assert scores == sorted(scores) and scores[-1] == 100 and len(set(scores)) == len(scores)
    assert 0 < spec.step_limit <= 400
    assert spec.rubric.count("- Score") == len(spec.stages)
    evaluation = set(range(100))
    demos = {spec.demo_layout(i) for i in range(100)}
    assert not evaluation & demos


def test_frame_check_tells_noise_and_blank_frames_from_real_ones():
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    blank = np.full((480, 640, 3), 17, dtype=np.uint8)
    ramp = np.tile(np.linspace(0, 255, 640, dtype=np.uint8)[None, :, None], (480, 1, 3))
    assert "noise" in scene.frame_problem(noise)
    assert "blank" in scene.frame_problem(blank)
    assert scene.frame_problem(ramp) is None


def test_placed_camera_looks_at_its_target():
    view = TASKS["lift"].scene.view
    pos = scene.camera_position(view)
    xy = scene.look_at_xyaxes(pos, np.array(view.target))
    right, up = xy[:3], xy[3:]
    forward = np.cross(up, right)  # a MuJoCo camera looks down its -Z axis, -(right x up)
    to_target = np.array(view.target) - pos
    assert np.isclose(np.linalg.norm(to_target), view.distance)
    assert abs(right @ up) < 1e-12 and np.isclose(np.linalg.norm(right), 1) and right[2] == 0
    assert np.allclose(forward, to_target / np.linalg.norm(to_target))


# --------------------------------------------------------------------------------------------------
# With the simulator (one Lift scene shared by the module; a few seconds)
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def franka():
    from roboicl_franka.embodiment import FrankaEmbodiment

    emb = FrankaEmbodiment()
    yield emb
    emb.close()


def _project(calib, point):
    """Pixel (u, v) of a world point, camera_to_world in the OpenGL convention."""
    T = np.linalg.inv(calib.camera_to_world)
    x, y, z = T[:3, :3] @ point + T[:3, 3]
    K = calib.intrinsics
    return K[0, 0] * x / -z + K[0, 2], K[1, 2] - K[1, 1] * y / -z


def test_two_camera_views_are_distinct_real_images(franka):
    obs = franka.reset(TASKS["lift"].spec, 0, 0)
    assert list(obs.images) == ["robot0_eye_in_hand", "third_person"] == list(franka.spec.camera_names)
    wrist, third = obs.images["robot0_eye_in_hand"], obs.images["third_person"]
    for img in (wrist, third):
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        assert scene.frame_problem(img) is None
    assert np.abs(wrist.astype(int) - third.astype(int)).mean() > 20
    assert not franka.observe(render=False).images


def test_calibration_projects_the_cube_onto_red_pixels(franka):
    obs = franka.reset(TASKS["lift"].spec, 2, 0)
    cube = np.array(franka.env.sim.data.body_xpos[franka.env.cube_body_id])
    calib = franka.calibration()
    assert franka.spec.head_camera in calib
    def red(img, u, v):
        patch = img[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3].reshape(-1, 3).mean(0)
        return patch[0] > 100 and patch[0] > 2 * patch[1]

    for cam in ("third_person", "robot0_eye_in_hand"):
        u, v = _project(calib[cam], cube)
        assert 0 <= u < 640 and 0 <= v < 480, cam
        assert red(obs.images[cam], u, v), cam  # the cube is red
        if abs(v - 240) > 30:  # the image is delivered right way up, not as OpenGL reads it
            assert not red(obs.images[cam], u, 479 - v), cam


def test_state_reports_the_grip_point_and_the_last_gripper_command(franka):
    obs = franka.reset(TASKS["lift"].spec, 0, 0)
    arm = obs.state.arms["arm"]
    assert arm.joints.shape == (7,) and arm.gripper == 1.0
    assert np.allclose(franka.chain.fk(arm.joints), arm.ee_pose, atol=1e-9)
    site = franka.env.sim.data.site_xpos[franka.env.sim.model.site_name2id("gripper0_right_grip_site")]
    assert np.allclose(arm.ee_pose[:3], site, atol=1e-9)
    franka.apply({"arm": arm.joints}, {"arm": 0.0})
    assert franka.observe(render=False).state.arms["arm"].gripper == 0.0
    assert franka.observe(render=False).step == 1


def _state(emb):
    return np.r_[emb.env.sim.data.qpos.copy(), emb.env.sim.data.qvel.copy()]


def test_reset_reproduces_a_layout_exactly(franka):
    lift = TASKS["lift"].spec

    def rollout(layout, seed):
        obs = franka.reset(lift, layout, seed)
        start = _state(franka)
        q = franka.joint_state()["arm"]
        for k in range(10):
            franka.apply({"arm": q + 0.01 * k}, {"arm": 0.0})
        return obs, start, _state(franka)

    obs_a, start_a, end_a = rollout(3, 7)
    _, start_b, _ = rollout(4, 7)
    _, start_c, _ = rollout(3, 8)
    obs_d, start_d, end_d = rollout(3, 7)
    assert not np.array_equal(start_a, start_b) and not np.array_equal(start_a, start_c)
    assert np.array_equal(start_a, start_d) and np.array_equal(end_a, end_d)
    for cam in obs_a.images:
        assert np.array_equal(obs_a.images[cam], obs_d.images[cam])


def _run_expert(emb, task: TaskSpec, layout: int, check_each_step=None):
    obs = emb.reset(task, layout, 0)
    expert = emb.expert()
    expert.reset()
    horizon = horizon_for(task.step_limit)
    executor = Executor(emb, emb.spec.with_bounds(task.max_translation_m, task.max_rotation_rad), horizon)
    idle = 0

    def stop(step):
        if check_each_step is not None:
            check_each_step(step)
        return emb.progress().success

    while obs.step < task.step_limit and not emb.progress().success:
        rows = expert.plan(horizon)
        assert rows.shape == (horizon, 7)
        assert np.all(np.linalg.norm(rows[:, :3], axis=1) <= emb.spec.max_translation_m + 1e-9)
        assert np.all(np.linalg.norm(rows[:, 3:6], axis=1) <= emb.spec.max_rotation_rad + 1e-9)
        result = executor.execute(ActionChunk(rows, expert.note), obs,
                                  max_steps=task.step_limit - obs.step, should_stop=stop)
        idle = idle + 1 if result.receipt.executed_steps == 0 else 0
        if idle > 3:
            break
        obs = emb.observe(render=False)
    return emb.progress(), obs.step


def test_staged_scores_follow_robosuites_success(franka):
    lift = TASKS["lift"].spec
    seen = []

    def check(step):
        p = franka.progress()
        seen.append((p.score, p.success, franka.check_success(), p.stages))

    progress, steps = _run_expert(franka, lift, 1, check)
    assert progress.success and progress.score == 100 and progress.stages == ("grasped", "lifted")
    scores = [s for s, *_ in seen]
    assert scores == sorted(scores) and scores[0] == 0  # monotone within the episode
    first = next(i for i, (_, ok, *_rest) in enumerate(seen) if ok)
    assert all(not rs for _, _, rs, _ in seen[:first]) and seen[first][2]
    assert any(s == 50 for s in scores)  # grasped before lifted
    assert steps < lift.step_limit


# --------------------------------------------------------------------------------------------------
# Slow: every task's expert through the core executor, task switching
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", TASK_NAMES)
def test_expert_solves_most_evaluation_layouts(franka, name):
    task = TASKS[name].spec
    results = [_run_expert(franka, task, layout) for layout in range(5)]
    wins = sum(p.success for p, _ in results)
    assert wins >= 4, [(p.score, s) for p, s in results]
    for progress, _ in results:
        if progress.success:
            assert progress.score == 100 and progress.stages[-1] == task.stages[-1].name
    # The new scene renders itself, not the previous task's (GL contexts are freed safely).
    obs = franka.observe(render=True)
    assert all(scene.frame_problem(img) is None for img in obs.images.values())


@pytest.mark.slow
def test_switching_back_and_forth_keeps_frames_right(franka):
    lift, stack = TASKS["lift"].spec, TASKS["stack"].spec
    first = franka.reset(lift, 0, 0)
    builds = franka.builds
    other = franka.reset(stack, 0, 0)
    again = franka.reset(lift, 0, 0)
    assert franka.builds == builds + 2
    for cam in first.images:
        assert np.array_equal(first.images[cam], again.images[cam])
        assert not np.array_equal(first.images[cam], other.images[cam])


@pytest.mark.slow
def test_a_layout_is_the_same_in_another_process_and_robosuite_stays_quiet(franka):
    code = (
        "import hashlib, numpy as np\n"
        "from roboicl_franka.embodiment import FrankaEmbodiment\n"
        "from roboicl_franka.tasks import TASKS\n"
        "e = FrankaEmbodiment(); e.reset(TASKS['lift'].spec, 5, 11)\n"
        "d = e.env.sim.data\n"
        "print(hashlib.sha256(np.r_[d.qpos, d.qvel].tobytes()).hexdigest()); e.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         check=True)
    franka.reset(TASKS["lift"].spec, 5, 11)
    here = hashlib.sha256(_state(franka).tobytes()).hexdigest()
    assert out.stdout.strip() == here
    assert "robosuite" not in out.stderr.lower() and "warning" not in out.stderr.lower(), out.stderr


def test_unknown_options_are_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="Known options: width=640, height=480, kp=1000.0"):
        plugins.registry().get("embodiment", "franka")(kpp=3)  # the registered factory is checked


def test_spec_matches_the_contract():
    from roboicl_core.contracts import Embodiment
    from roboicl_franka.embodiment import FrankaEmbodiment, franka_spec

    spec = franka_spec()
    assert spec.action_dim == 7 and spec.control_hz == 25
    assert spec.head_camera == "third_person"
    assert spec.arms[0].joint_names == tuple(f"robot0_joint{i}" for i in range(1, 8))
    assert isinstance(FrankaEmbodiment(), Embodiment)
    # The executable bounds (benchmarks/bench_bounds.py), not the generic 0.03 m / 0.15 rad default.
    assert math.isclose(spec.max_translation_m, 0.01) and math.isclose(spec.max_rotation_rad, 0.015)
