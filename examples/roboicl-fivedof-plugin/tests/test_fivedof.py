"""What this plugin's author checks: the hook, the Embodiment contract, the expert, the bounds, the gate.

Run from this directory with ``pytest`` once the package is importable (``pip install .``, or
``PYTHONPATH=src``).
"""

from __future__ import annotations

import numpy as np
import pytest
from roboicl_fivedof_plugin import plugin
from roboicl_fivedof_plugin.gate import SmallStepGate
from roboicl_fivedof_plugin.tasks import LIFT_BLOCK

from roboicl_core.contracts import Embodiment, Expert, Gate, GateContext
from roboicl_core.demo_store import record_demonstration
from roboicl_core.horizon import horizon_for
from roboicl_core.probes import AXES, bound_probe
from roboicl_core.settings import auto_blocks
from roboicl_core.types import ArmState, RobotState


@pytest.fixture(scope="module")
def arm():
    emb = plugin.make_fivedof(width=64, height=48)
    yield emb
    emb.close()


def test_the_hook_registers_the_robot_its_task_and_the_gate():
    registered: dict = {}

    class Registrar:  # what roboicl_register(registrar) receives, reduced to the kinds used here
        def embodiment(name, factory):
            registered[("embodiment", name)] = factory

        def gate(name, factory):
            registered[("gate", name)] = factory

        def task(spec):
            registered[("task", spec.name)] = spec

    plugin.roboicl_register(registrar=Registrar)
    assert set(registered) == {("embodiment", "fivedof"), ("task", "lift_block"), ("gate", "small_steps")}


def test_the_arm_meets_the_embodiment_contract_with_two_cameras(arm):
    assert isinstance(arm, Embodiment)
    assert arm.spec.action_dim == 7 and arm.spec.camera_names == ("front", "wrist")
    obs = arm.reset(LIFT_BLOCK, layout=0, seed=0)
    assert {k: v.shape for k, v in obs.images.items()} == {"front": (48, 64, 3), "wrist": (48, 64, 3)}
    assert min(img.std() for img in obs.images.values()) > 5  # real pictures, not blank frames
    state = obs.state.arms["arm"]
    assert state.joints.shape == (5,) and state.gripper == 1.0
    # The chain's controlled point (the grip site, as a tip offset) is where MuJoCo puts the site.
    np.testing.assert_allclose(arm.chain.fk(state.joints)[:3], state.ee_pose[:3], atol=1e-6)
    assert set(arm.calibration()) == {"front", "wrist"}
    assert arm.progress().score == 0.0 and isinstance(arm.expert(), Expert)


def test_the_expert_lifts_the_block_with_frames_enough_for_one_shot(arm):
    h, j = horizon_for(LIFT_BLOCK.step_limit), auto_blocks(1)
    for i in range(3):
        traj = record_demonstration(arm, LIFT_BLOCK, LIFT_BLOCK.demo_layout(i), seed=0)
        assert traj.success and arm.progress().stages == ("reach", "grasp", "lift")
        assert (j - 1) * h <= traj.num_frames - 1 - h and traj.num_frames - 1 < LIFT_BLOCK.step_limit
        assert np.count_nonzero(np.diff(traj.actions[:, 6])) == 1  # one grasp


def test_the_published_bounds_execute(arm):
    # At 0.1 rad a step a rotation about world y (in the arm's plane) ran 30 % of its rows; 0.06 runs all.
    # A rotation out of the plane runs too: position priority reaches the position and counts only that.
    for axis, _ in enumerate(AXES):
        assert bound_probe(arm, LIFT_BLOCK, 0, axis, 0.9).executed_share >= 0.95


def _context(rows: np.ndarray, executed: np.ndarray) -> GateContext:
    state = RobotState({"arm": ArmState(np.zeros(5), 1.0, np.r_[0.3, 0, 0.15, 1, 0, 0, 0])})
    return GateContext(state=state, latest_tracking={}, controller_events=(), execution_note="", remaining_rows=rows,
                       segment_length=5, executed_rows=executed, step=5, step_limit=200, arm_names=("arm",),
                       plan_rows=10, segment_index=0, reused_steps=0, plan_start_step=0, max_translation_m=0.02,
                       max_rotation_rad=0.1)


def test_the_gate_reuses_small_steps_that_hold_the_gripper():
    gate = SmallStepGate()
    assert isinstance(gate, Gate)
    slow, fast = np.tile([0.004, 0, 0, 0, 0, 0, 1.0], (5, 1)), np.tile([0.015, 0, 0, 0, 0, 0, 1.0], (5, 1))
    closing = slow.copy()
    closing[:, 6] = 0.0
    assert gate.judge(_context(slow, slow)).approve
    assert not gate.judge(_context(fast, slow)).approve
    assert not gate.judge(_context(closing, slow)).approve
    assert SmallStepGate(allow_gripper_change=True).judge(_context(closing, slow)).approve
