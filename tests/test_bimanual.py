"""The ``bimanual`` embodiment: scene, cameras, calibration, layouts, stages, privacy, experts."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from roboicl_bimanual import suite  # noqa: E402
from roboicl_bimanual.embodiment import BimanualEmbodiment, UnknownTaskError  # noqa: E402
from roboicl_bimanual.plugin import make_bimanual  # noqa: E402
from roboicl_bimanual.rollout import run_expert  # noqa: E402
from roboicl_bimanual.tasks import TASKS, TASKS_BY_NAME  # noqa: E402
from roboicl_core import plugins  # noqa: E402
from roboicl_core.contracts import Embodiment  # noqa: E402
from roboicl_core.execution import Executor  # noqa: E402
from roboicl_core.types import TASK_CATEGORIES, ActionChunk  # noqa: E402

PICK = TASKS_BY_NAME["pick_by_language"]


@pytest.fixture(scope="module")
def emb():
    e = BimanualEmbodiment()
    yield e
    e.close()


# --------------------------------------------------------------------------------------------------
# Spec, scene, cameras
# --------------------------------------------------------------------------------------------------


def test_spec_matches_the_issue(emb):
    spec = emb.spec
    assert isinstance(emb, Embodiment)
    assert spec.name == "bimanual" and spec.action_dim == 14 and spec.control_hz == 25
    assert spec.arm_names == ("left", "right")
    assert spec.camera_names == ("left_wrist", "head", "right_wrist")
    assert spec.head_camera == "head"
    assert spec.arms[0].controlled_frame == "vx300s_left/gripper_link"
    assert spec.arms[1].state_prefix == "right_"
    assert all(a.dof == 6 for a in spec.arms)


def test_scene_loads_with_task_objects(emb):
    obs = emb.reset(PICK, 0, 0)
    m = emb._scene.model
    assert m.nu == 16 and m.opt.timestep == pytest.approx(0.002)
    assert {"red_cube", "red_cylinder", "blue_cube", "green_cylinder"} <= {m.body(i).name for i in range(m.nbody)}
    assert obs.step == 0
    # Objects rest on the table after the settle time instead of sinking into it.
    for name, (x, y, _) in emb.layout.poses.items():
        p = emb.world.pos(name)
        assert p[:2] == pytest.approx([x, y], abs=0.01)
        assert emb.world.bottom_z(name) == pytest.approx(0.0, abs=0.002)


def test_cameras_render_distinct_non_blank_views(emb):
    obs = emb.reset(PICK, 0, 0)
    assert set(obs.images) == {"left_wrist", "head", "right_wrist"}
    views = [obs.images[c] for c in emb.spec.camera_names]
    for img in views:
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        assert img.std() > 10  # not a blank frame
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(views[i].astype(int) - views[j].astype(int)).mean() > 5
    assert emb.observe(render=False).images == {}


def test_head_calibration_projects_the_red_cube_onto_red_pixels(emb):
    obs = emb.reset(PICK, 0, 0)
    cal = emb.calibration()["head"]
    K, T = cal.intrinsics, cal.camera_to_world
    assert (cal.width, cal.height) == (640, 480)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    p_cam = T[:3, :3].T @ (emb.world.pos("red_cube") - T[:3, 3])
    assert p_cam[2] < 0  # in front of the camera: OpenGL cameras look along -Z
    u = K[0, 2] + K[0, 0] * p_cam[0] / -p_cam[2]
    v = K[1, 2] - K[1, 1] * p_cam[1] / -p_cam[2]
    r, g, b = obs.images["head"][int(round(v)), int(round(u))].astype(int)
    assert r > 120 and r > 2 * g and r > 2 * b


# --------------------------------------------------------------------------------------------------
# Layouts and privacy
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("task", [t.name for t in TASKS])
def test_layout_is_reproducible_from_its_index(task):
    a, b = suite.layout(task, 3), suite.layout(task, 3)
    assert a.poses == b.poses and a.params == b.params
    assert suite.layout(task, 4).poses != a.poses
    demo = suite.layout(task, TASKS_BY_NAME[task].demo_layout(0))
    assert demo.index >= TASKS_BY_NAME[task].demo_layout_offset
    assert all(demo.poses != suite.layout(task, i).poses for i in range(20))


def test_reset_places_the_same_layout_again(emb):
    emb.reset(TASKS_BY_NAME["stack_by_language"], 2, 0)
    first = {n: emb.world.pos(n) for n in emb.world.objects}
    emb.reset(PICK, 1, 0)
    emb.reset(TASKS_BY_NAME["stack_by_language"], 2, 7)
    for n, p in first.items():
        assert emb.world.pos(n) == pytest.approx(p, abs=1e-9)


def test_observation_holds_only_proprioception(emb):
    obs = emb.reset(TASKS_BY_NAME["cover_blocks"], 0, 0)
    state = obs.state.to_json(emb.spec)
    assert set(state) == {
        f"{a}_{k}" for a in ("left", "right") for k in ("arm_joint_state", "ee_joint_state", "ee_pose")
    }
    assert [len(state[f"left_{k}"]) for k in ("arm_joint_state", "ee_joint_state", "ee_pose")] == [6, 1, 7]
    assert set(obs.images) == set(emb.spec.camera_names)
    text = json.dumps(state) + repr(obs.state)
    for name in emb.world.objects:
        assert name not in text
    assert not hasattr(obs, "progress") and not hasattr(obs.state, "objects")
    # The link-6 pose in the state is the gripper_link body pose, nothing else.
    assert np.allclose(obs.state.arms["left"].ee_pose, emb.world.ee_pose("left"))


def test_unknown_task_and_option_name_the_fix(emb):
    with pytest.raises(UnknownTaskError, match="pick_by_language"):
        emb.reset(TASKS_BY_NAME["pick_by_language"].__class__(**{**PICK.__dict__, "name": "nope"}), 0, 0)
    with pytest.raises(ValueError, match="Known options: render"):
        plugins.registry().get("embodiment", "bimanual")(colour="red")


# --------------------------------------------------------------------------------------------------
# Control through the core executor
# --------------------------------------------------------------------------------------------------


def test_ik_and_apply_track_a_chunk_through_the_executor(emb):
    obs = emb.reset(PICK, 0, 0)
    start = obs.state.arms["left"].ee_pose.copy()
    rows = np.zeros((10, 14))
    rows[:, 0] = 0.01  # left arm: +1 cm along world x per step
    rows[:, 6] = 0.0  # left gripper closes
    rows[:, 13] = 1.0
    result = Executor(emb, emb.spec, 10).execute(ActionChunk(rows, "move right"), obs)
    assert result.receipt.executed_steps == 10 and not result.rejected
    moved = result.observation.state.arms["left"].ee_pose[:3] - start[:3]
    assert moved[0] == pytest.approx(0.10, abs=0.015) and abs(moved[1]) < 0.01
    assert result.observation.state.arms["left"].gripper == 0.0
    assert emb.world.finger_opening("left") < 0.2  # fingers followed the command
    assert emb.world.finger_opening("right") > 0.9


def test_stage_predicates_fire_in_order(emb):
    r = run_expert(emb, PICK, 0)
    names = [s.name for s in PICK.stages]
    reached = [name for name, _ in r.stage_history]
    assert reached == names
    steps = [step for _, step in r.stage_history]
    assert steps == sorted(steps) and steps[0] > 0
    assert r.progress.success and r.progress.score == 100
    assert r.rejected == 0


def test_progress_starts_at_zero_and_expert_obeys_the_bounds(emb):
    emb.reset(TASKS_BY_NAME["insert_peg"], 0, 0)
    assert emb.progress().score == 0 and emb.progress().stages == ()
    expert = emb.expert()
    expert.reset()
    rows = expert.plan(10)
    assert rows.shape == (10, 14)
    for a in range(2):
        block = rows[:, 7 * a : 7 * a + 7]
        assert np.linalg.norm(block[:, :3], axis=1).max() <= emb.spec.max_translation_m
        assert np.linalg.norm(block[:, 3:6], axis=1).max() <= emb.spec.max_rotation_rad
        assert ((block[:, 6] >= 0) & (block[:, 6] <= 1)).all()
    assert expert.note


def test_task_suite_has_two_tasks_per_category():
    cats = [t.category for t in TASKS]
    assert sorted(cats) == sorted(list(TASK_CATEGORIES) * 2)
    for t in TASKS:
        assert t.embodiment == "bimanual" and 300 <= t.step_limit <= 900
        assert [s.score for s in t.stages] == sorted(s.score for s in t.stages) and t.stages[-1].score == 100


@pytest.mark.parametrize("task", [None, *[t.name for t in TASKS]])
def test_hydra_configs_select_the_embodiment_and_its_tasks(task):
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from roboicl_core import plugins
    from roboicl_core.settings import resolve

    overrides = ["run_dir=/tmp/roboicl-test", "embodiment=bimanual"] + ([f"task={task}"] if task else [])
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = OmegaConf.to_container(compose("config", overrides=overrides), resolve=True)
    settings = resolve(cfg, plugins.registry())
    assert settings.embodiment == "bimanual"
    assert [t.name for t in settings.tasks] == [task or "pick_by_language"]
    factory = plugins.registry().get("embodiment", "bimanual")
    assert factory.factory is make_bimanual  # handed out checked (options.Checked)


def test_plugin_registers_without_importing_mujoco():
    code = (
        "import sys; import roboicl_bimanual.plugin as p; "
        "from roboicl_core import plugins; r = plugins.registry(); "
        "assert 'bimanual' in r.names('embodiment'), r.names('embodiment'); "
        "assert len(r.tasks_for('bimanual')) == 8; "
        "assert 'mujoco' not in sys.modules; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


# --------------------------------------------------------------------------------------------------
# Every expert solves its task (slow: ~40 s on two cores)
# --------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("task", [t.name for t in TASKS])
def test_expert_reaches_the_final_stage_on_most_layouts(emb, task):
    spec = TASKS_BY_NAME[task]
    results = [run_expert(emb, spec, layout) for layout in range(5)]
    solved = [r.layout for r in results if r.progress.success]
    assert len(solved) >= 4, [(r.layout, r.progress.stages, r.events[:2]) for r in results]


def test_a_recovery_sequence_is_passed_over_unless_a_retry_needs_it():
    from types import SimpleNamespace

    from roboicl_bimanual.expert import ScriptedExpert
    from roboicl_bimanual.scripts import recovery
    from roboicl_bimanual.waypoints import Waypoint

    state = {"held": True}
    world = SimpleNamespace(ee_pose=lambda arm: np.zeros(7))
    emb = SimpleNamespace(world=world, layout=None, step=0)
    hold = {"right": lambda w, prev: prev}
    script = lambda w, lay: [  # noqa: E731
        Waypoint("pick", hold),
        *recovery([Waypoint("pick again: approach", hold), Waypoint("pick again: close", hold)],
                  lambda w: state["held"]),
        Waypoint("place", hold, check=lambda w: state["held"], retry="pick again: approach"),
    ]
    expert = ScriptedExpert(emb, script)
    assert expert._skipped(1) == 3  # held: straight from the pick to the place
    state["held"] = False
    assert expert._skipped(1) == 1  # dropped: the recovery runs
    assert expert._skipped(2) == 2  # only its first waypoint decides
    expert._idx = 3
    expert._sync()  # the place's check fails: its retry jumps into the recovery
    assert expert._idx == 1
