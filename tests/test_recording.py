"""The demonstration recorder: H-row chunks an expert opts into, the step limit, refused rows and
the report of a recording that fails, on the MuJoCo toy arm (a real simulator, milliseconds a step)."""

from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from roboicl_core.demo_store import DemoStore, DemoStoreError, ensure_demonstrations, record_demonstration
from roboicl_core.geometry import accumulate_pose
from tests.support import REPO
from tests.support.toy_arm import IMAGE_H, IMAGE_W, REACH_TASK, TOY_ARM_SPEC, ToyArm

#: The lagging servo's gain: each control step it moves a quarter of the way to its set-point.
LAG = 0.25
#: The lagging arm's expert moves at a quarter of the per-step bound, so the continuity guard
#: (0.15 rad between a target and the observed joints) passes while targets run ahead of the arm.
SPEED = 0.25


class BlindArm(ToyArm):
    """The toy arm with a camera that shows nothing: the recorder never reads pixels, and software
    rendering costs a busy machine 0.2 s a frame."""

    def render(self):
        return np.zeros((IMAGE_H, IMAGE_W, 3), dtype=np.uint8)


class LaggingArm(BlindArm):
    """The toy arm behind a first-order servo, with an expert that asks for ``record_rows`` rows."""

    def __init__(self, record_rows: object = 1, jump_at: int | None = None) -> None:
        super().__init__()
        self.record_rows, self.jump_at = record_rows, jump_at

    def apply(self, joint_targets, grippers):
        q = self.joint_state()["arm"]
        super().apply({"arm": q + LAG * (np.asarray(joint_targets["arm"], float) - q)}, grippers)

    def expert(self):
        arm, inner = self, super().expert()

        class Expert:
            record_rows = arm.record_rows

            def reset(self):
                inner.reset()

            def plan(self, horizon):
                rows = inner.plan(horizon)
                rows[:, :3] *= SPEED
                if arm.jump_at is not None and arm.jump_at < horizon:
                    rows[arm.jump_at, 0] = 1.0  # a 1 m jump no guard lets through
                return rows

        return Expert()


def recorded(arm, step_limit=None):
    try:
        return record_demonstration(arm, REACH_TASK, REACH_TASK.demo_layout(0), seed=0, step_limit=step_limit)
    finally:
        arm.close()


def test_h_row_chunks_an_expert_opts_into_drive_a_lagging_arm_there_within_a_limit_one_row_chunks_miss():
    # H = 5 at the reach task's 100 steps: the servo's lag costs once a chunk instead of once a row.
    one_row = recorded(LaggingArm(record_rows=1))
    chunked = recorded(LaggingArm(record_rows="horizon"))
    assert (one_row.success, one_row.meta["ended_by"], len(one_row.actions)) == (False, "step_limit", 100)
    assert "chunk_rows" not in one_row.meta  # the default recorder is the one-row one
    assert chunked.success and chunked.meta["ended_by"] == "success" and chunked.meta["chunk_rows"] == 5
    assert len(chunked.actions) < 100
    chunked.check(TOY_ARM_SPEC)
    # Within a chunk the targets accumulate on the commanded poses, not on the lagging observed ones.
    for k in range(1, 5):
        step = accumulate_pose(chunked.targets[k - 1]["arm"].pose, chunked.actions[k, :6])
        np.testing.assert_allclose(chunked.targets[k]["arm"].pose, step, atol=1e-6)
        lag = np.linalg.norm(chunked.states[k].arms["arm"].ee_pose[:3] - chunked.targets[k - 1]["arm"].pose[:3])
        assert lag > 1e-3


def test_the_step_limit_bounds_a_recording_and_the_failure_names_each_layout(tmp_path):
    traj = recorded(BlindArm(), step_limit=3)
    assert not traj.success and len(traj.actions) == 3 and traj.num_frames == 4
    assert traj.meta["ended_by"] == "step_limit" and traj.meta["score"] == 0.0
    with pytest.raises(DemoStoreError) as err:
        ensure_demonstrations(DemoStore(tmp_path), BlindArm, REACH_TASK, count=1, progress=False, step_limit=3)
    message = str(err.value)
    assert "succeeded on only 0 of 4 demonstration layouts of toy_arm/reach" in message
    for i in range(4):
        assert f"layout {REACH_TASK.demo_layout(i)}: score 0.0, reached the step limit of 3 steps" in message
    assert "raise the step limit (`record ... step_limit=N`)" in message
    # The same arm and task with the task's own limit records.
    ensure_demonstrations(DemoStore(tmp_path), BlindArm, REACH_TASK, count=1, progress=False)
    assert DemoStore(tmp_path).count("toy_arm", "reach") == 1


def test_a_refused_row_ends_the_recording_and_is_its_reason():
    traj = recorded(LaggingArm(record_rows=1, jump_at=0))
    assert not traj.success and len(traj.actions) == 0 and traj.meta["ended_by"] == "refusal"
    assert traj.meta["refusal"].startswith("action_rejected_") and "at row 0" in traj.meta["refusal"]
    # In an H-row chunk the rows before the refused one run and are kept.
    traj = recorded(LaggingArm(record_rows=5, jump_at=3))
    assert len(traj.actions) == 3 and traj.num_frames == 4 and traj.meta["ended_by"] == "refusal"
    assert "at row 3" in traj.meta["refusal"]


def test_a_failed_recording_reports_each_layouts_score_ending_and_refusal(tmp_path):
    with pytest.raises(DemoStoreError) as err:
        ensure_demonstrations(DemoStore(tmp_path), lambda: LaggingArm(record_rows=5, jump_at=3), REACH_TASK,
                              count=2, max_attempts=2, progress=False)
    (line,) = str(err.value).splitlines()
    assert "succeeded on only 0 of 2" in line
    for i in range(2):
        assert f"layout {REACH_TASK.demo_layout(i)}: score 0.0, ended at step 3 by a refused row: action_rejected_" in line
    assert "step_limit=N" not in line  # no recording ran out of steps
    assert not DemoStore(tmp_path).path("toy_arm", "reach").exists()


@pytest.mark.parametrize("rows", [0, -1, "auto", 2.5, True])
def test_an_invalid_record_rows_names_the_expert_and_the_values(rows):
    with pytest.raises(DemoStoreError, match=r"Expert.record_rows=.* is not valid; use 1 .*'horizon'"):
        recorded(LaggingArm(record_rows=rows))


def test_the_record_command_passes_its_step_limit_to_the_recorder(tmp_path, monkeypatch):
    from roboicl_core import app, plugins

    class Registry:
        def get(self, kind, name):
            assert (kind, name) == ("embodiment", "toy_arm")
            return BlindArm

    monkeypatch.setattr(plugins, "registry", lambda: Registry())
    settings = SimpleNamespace(demo_store=str(tmp_path), embodiment="toy_arm", embodiment_options={},
                               tasks=[REACH_TASK], repair=False, append=False, episodes=1, seed=0,
                               step_limit_for=lambda task: 2)
    with pytest.raises(DemoStoreError, match="reached the step limit of 2 steps"):
        app._record(settings)


@pytest.mark.slow
def test_record_step_limit_on_the_franka_ends_each_layout_there_and_says_so(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "egl", "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    out = subprocess.run(
        [sys.executable, "-m", "roboicl_core", "record", "embodiment=franka", "task=lift", "episodes=1",
         "step_limit=4", f"demo_store={tmp_path / 'demos'}", f"hydra.run.dir={tmp_path / 'rec'}"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    (line,) = [ln for ln in out.stderr.splitlines() if ln.startswith("roboicl: error:")]
    assert "Traceback" not in out.stderr and "succeeded on only 0 of 4" in line
    assert line.count("reached the step limit of 4 steps") == 4


@pytest.mark.slow
def test_the_franka_expert_opted_into_h_row_chunks_records_a_successful_lift():
    from roboicl_core import plugins

    registry = plugins.registry()
    task, embodiment = registry.task("franka", "lift"), registry.get("embodiment", "franka")()
    expert = embodiment.expert

    def chunked_expert():
        e = expert()
        e.record_rows = "horizon"
        return e

    embodiment.expert = chunked_expert
    try:
        traj = record_demonstration(embodiment, task, task.demo_layout(0), seed=0)
    finally:
        embodiment.close()
    assert traj.success and traj.meta["chunk_rows"] == 5 and traj.meta["ended_by"] == "success"
    traj.check(embodiment.spec.for_task(task))
    assert 20 < len(traj.actions) < task.step_limit
