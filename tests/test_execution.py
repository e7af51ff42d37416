import hashlib
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from roboicl_core.contracts import Embodiment
from roboicl_core.execution import (
    ExecutionResult,
    Executor,
    _joint_delta,
    tracking_residual,
)
from roboicl_core.geometry import accumulate_pose, quat_from_rotvec
from roboicl_core.grammar import command_json, ledger_sha256
from roboicl_core.types import (
    ActionChunk,
    ArmCommand,
    ArmSpec,
    ArmState,
    IKResult,
    InvalidActionReceipt,
    Observation,
    RobotState,
)
from roboicl_core.validation import parse_act
from tests.support.toy_arm import JOINTS, REACH_TASK, TOY_ARM_SPEC, ToyArm

H = 5


# --------------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------------


class DualToy:
    """Two toy arms driven as one bimanual embodiment (arms ``left``/``right``, prefixed state keys)."""

    def __init__(self):
        self.left, self.right = ToyArm(), ToyArm()
        self.spec = replace(
            TOY_ARM_SPEC,
            name="dual_toy",
            arms=(ArmSpec("left", JOINTS, "link6", "left_"), ArmSpec("right", JOINTS, "link6", "right_")),
        )
        self.applied = 0

    def _arms(self):
        return {"left": self.left, "right": self.right}

    def tasks(self):
        return ()

    def reset(self, task, layout, seed):
        return self.observe()

    def observe(self, render=False):
        arms = {n: a.observe(render=False).state.arms["arm"] for n, a in self._arms().items()}
        return Observation(step=self.left.step, state=RobotState(arms))

    def joint_state(self):
        return {n: a.joint_state()["arm"] for n, a in self._arms().items()}

    def solve_ik(self, targets, seed_q):
        return {n: a.chain.solve(targets[n], seed_q[n]) for n, a in self._arms().items() if n in targets}

    def apply(self, joint_targets, grippers):
        self.applied += 1
        for n, a in self._arms().items():
            a.apply({"arm": joint_targets[n]}, {"arm": grippers[n]})

    def calibration(self):
        return {}

    def progress(self):
        return self.left.progress()

    def expert(self):
        return self.left.expert()

    def close(self):
        self.left.close()
        self.right.close()


class BlockedToyArm(ToyArm):
    """A toy arm whose joints are held where they are: commands are accepted but never followed."""

    def apply(self, joint_targets, grippers):
        super().apply(self.joint_state(), grippers)


def act(rows, note="move", **extra):
    return json.dumps({"actions": rows, "execution_note": note, **extra})


def zero_rows(h=H, width=7, gripper=1.0):
    row = [0.0] * width
    for g in range(6, width, 7):
        row[g] = gripper
    return [list(row) for _ in range(h)]


def chunk(rows):
    return ActionChunk(rows=np.asarray(rows, dtype=float), note="test")


def moving_rows(h=H, dx=0.01, drz=0.05, gripper=0.5):
    return [[dx, 0.0, 0.0, 0.0, 0.0, drz, gripper] for _ in range(h)]


def invalid(arguments, spec=TOY_ARM_SPEC, horizon=H, step=7):
    out = parse_act(arguments, spec, horizon, step)
    assert isinstance(out, InvalidActionReceipt), out
    assert out.observation_step == step and out.executed_steps == 0
    assert out.to_json()["error"] == "invalid_action_tensor"
    return out.detail


@pytest.fixture
def arm():
    a = ToyArm()
    yield a
    a.close()


# --------------------------------------------------------------------------------------------------
# parse_act
# --------------------------------------------------------------------------------------------------


def test_valid_act_parses_without_changes():
    rows = moving_rows()
    rows[2] = [0.03, 0, 0, 0, 0, 0.15, 0]  # exactly on the bounds, gripper closed
    rows[3] = [0.0, 0.03 + 9e-7, 0, 0, 0, 0, 1]  # within the 1e-6 tolerance
    out = parse_act(act(rows, "reach"), TOY_ARM_SPEC, H, 0)
    assert isinstance(out, ActionChunk)
    assert out.note == "reach" and out.rows.shape == (H, 7)
    assert np.array_equal(out.rows, np.asarray(rows, dtype=float))
    assert isinstance(parse_act(act(zero_rows(), "x" * 400), TOY_ARM_SPEC, H, 0), ActionChunk)
    assert isinstance(parse_act(act([[0, 0, 0, 0, 0, 0, 1]] * H), TOY_ARM_SPEC, H, 0), ActionChunk)


def test_unparseable_json():
    assert "not valid JSON" in invalid('{"actions": [[0,0')
    assert "not valid JSON" in invalid("")
    assert "JSON string" in invalid(None)


def test_top_level_must_be_an_object():
    assert "got a JSON array" in invalid(json.dumps(zero_rows()))
    assert "got a JSON string" in invalid(json.dumps("hi"))


def test_missing_extra_and_duplicate_fields():
    assert "missing field 'execution_note'" in invalid(json.dumps({"actions": zero_rows()}))
    assert "missing field 'actions'" in invalid(json.dumps({"execution_note": ""}))
    assert "unexpected field 'confidence'" in invalid(act(zero_rows(), confidence=0.9))
    rows = json.dumps(zero_rows())
    dup = f'{{"actions": {rows}, "actions": {rows}, "execution_note": ""}}'
    assert "'actions' appears more than once" in invalid(dup)


def test_row_count_must_equal_the_horizon():
    detail = invalid(act(zero_rows(4)))
    assert "actions has 4 rows" in detail and "exactly 5 rows of 7 numbers" in detail
    assert "actions has 6 rows" in invalid(act(zero_rows(6)))
    assert "must be an array" in invalid(act("left"))


def test_row_width_names_the_layout():
    rows = zero_rows()
    rows[3] = [0.0] * 6
    assert invalid(act(rows)) == (
        "actions row 3 has 6 numbers; each row needs exactly 7 ([dx, dy, dz, rx, ry, rz, gripper])"
    )
    dual = DualToy().spec
    rows = zero_rows(width=14)
    rows[3] = [0.0] * 6
    assert invalid(act(rows), spec=dual) == (
        "actions row 3 has 6 numbers; each row needs exactly 14 "
        "([left: dx, dy, dz, rx, ry, rz, gripper | right: dx, dy, dz, rx, ry, rz, gripper])"
    )
    rows = zero_rows()
    rows[1] = 0.5
    assert "actions row 1 is a JSON number" in invalid(act(rows))


@pytest.mark.parametrize(
    "value, expected",
    [("0.1", "is a JSON string"), (None, "is a JSON null"), ([0.1], "is a JSON array"),
     (True, "is a boolean"), (False, "is a boolean")],
)
def test_non_numbers_are_rejected(value, expected):
    rows = zero_rows()
    rows[2][4] = value
    detail = invalid(act(rows))
    assert detail.startswith("actions row 2 column 4 (arm ry)") and expected in detail


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_are_rejected(literal):
    text = act(zero_rows()).replace("0.0", literal, 1)
    detail = invalid(text)
    assert "actions row 0 column 0 (arm dx)" in detail and "finite" in detail


def test_note_must_be_a_short_string():
    assert "execution_note must be a string, got a JSON number" in invalid(act(zero_rows(), 5))
    assert "execution_note has 401 characters; the limit is 400" in invalid(act(zero_rows(), "x" * 401))


@pytest.mark.parametrize("g", [-0.01, 1.01, 2])
def test_gripper_outside_unit_interval(g):
    rows = zero_rows()
    rows[4][6] = g
    assert f"actions row 4: arm gripper {g:g} is outside [0, 1]" in invalid(act(rows))


def test_translation_bound_is_a_norm_not_per_axis():
    rows = zero_rows()
    rows[1][:3] = [0.02, 0.02, 0.02]  # every axis within 0.03, norm 0.0346
    detail = invalid(act(rows))
    assert "actions row 1: arm translation norm 0.034641 m exceeds the per-step bound 0.03 m" in detail
    rows[1][:3] = [0.0, 0.0, 0.03 + 2e-6]
    assert "translation norm" in invalid(act(rows))


def test_rotation_bound_is_a_norm_and_names_arm_and_row():
    dual = DualToy().spec
    rows = zero_rows(width=14)
    rows[3][10:13] = [0.1, 0.1, 0.1]  # right arm rotvec, norm 0.1732
    detail = invalid(act(rows), spec=dual)
    assert "actions row 3: right rotation norm 0.173205 rad exceeds the per-step bound 0.15 rad" in detail


def test_task_bound_overrides_apply():
    rows = zero_rows()
    rows[0][:3] = [0.031, 0, 0]
    assert "translation norm" in invalid(act(rows))
    assert isinstance(parse_act(act(rows), TOY_ARM_SPEC.with_bounds(0.031), H, 0), ActionChunk)


def test_several_bound_violations_are_summarised():
    rows = [[0.05, 0, 0, 0, 0, 0.3, 1.5] for _ in range(H)]
    detail = invalid(act(rows))
    assert "(and 12 more)" in detail and len(detail) <= 500


def test_hostile_payloads_do_not_crash():
    assert "nest too deeply" in invalid('{"actions": ' + "[" * 200_000 + "]" * 200_000 + "}")
    assert "over the 1000000 limit" in invalid(act(zero_rows(), "x" * 1_000_001))
    big_int = act(zero_rows()).replace("0.0", "9" * 5000, 1)
    detail = invalid(big_int)
    assert "JSON" in detail or "too large" in detail
    assert "too large" in invalid(act(zero_rows()).replace("0.0", "1" + "0" * 400, 1))
    assert "not UTF-8" in invalid(b"\xff\xfe")


# --------------------------------------------------------------------------------------------------
# receipt helpers
# --------------------------------------------------------------------------------------------------


def test_ledger_hash():
    assert ledger_sha256([]) == hashlib.sha256(b"[]").hexdigest()
    ledger = [{"step": 1, "command": {"ee_pose": [0.5, 0.25], "ee_joint_state": [1.0]}}]
    text = '[{"command": {"ee_joint_state": [1.0], "ee_pose": [0.5, 0.25]}, "step": 1}]'
    assert ledger_sha256(ledger) == hashlib.sha256(text.encode()).hexdigest()


def test_command_json_prefixes_float32_and_six_decimals():
    spec = DualToy().spec
    pose = np.array([0.1234567891, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0])
    out = command_json(spec, {"left": ArmCommand(pose, 0.3), "right": ArmCommand(pose, 1.0)})
    assert list(out) == ["left_ee_pose", "left_ee_joint_state", "right_ee_pose", "right_ee_joint_state"]
    # The float32 command a robot receives, written with the six decimals of the action rows (not
    # float32's 17-digit repr 0.12345679104328156).
    assert out["left_ee_pose"][0] == round(float(np.float32(0.1234567891)), 6) == 0.123457
    assert out["left_ee_joint_state"] == [0.3]
    assert all(len(repr(v).split(".")[-1]) <= 6 for v in out["left_ee_pose"])
    single = command_json(TOY_ARM_SPEC, {"arm": ArmCommand(pose, 1.0)})
    assert list(single) == ["ee_pose", "ee_joint_state"]


def test_tracking_residual_known_values():
    q = quat_from_rotvec([0, 0, 0.2])
    cmd = {"arm": ArmCommand(np.r_[0.0, 0.0, 0.0, q], 1.0)}
    state = RobotState({"arm": ArmState(np.zeros(6), 0.0, np.array([0.03, 0.04, 0, 1, 0, 0, 0]))})
    res = tracking_residual(TOY_ARM_SPEC, cmd, state)
    assert res == {"arm": {"position_error_m": pytest.approx(0.05),
                           "orientation_error_rad": pytest.approx(0.2)}}
    res = tracking_residual(TOY_ARM_SPEC, cmd, state, {"arm": np.full(6, 0.1)})
    assert res["arm"]["max_joint_error_rad"] == pytest.approx(0.1)


def test_periodic_joint_differences_wrap():
    a, b = np.array([3.1, 3.1]), np.array([-3.1, -3.1])
    assert np.allclose(_joint_delta(a, b, np.array([True, False])), [6.2 - 2 * math.pi, 6.2])
    assert np.allclose(_joint_delta(a, b, None), [6.2, 6.2])


# --------------------------------------------------------------------------------------------------
# Executor on the toy arm
# --------------------------------------------------------------------------------------------------


def test_toy_arm_satisfies_the_contract(arm):
    assert isinstance(arm, Embodiment)
    assert isinstance(DualToy(), Embodiment)


def test_full_chunk_executes_and_the_receipt_is_built_from_the_ledger(arm):
    obs = arm.observe(render=False)
    rows = moving_rows()
    result = Executor(arm, arm.spec, H).execute(chunk(rows), obs)
    assert isinstance(result, ExecutionResult)
    r = result.receipt
    assert (r.start_step, r.end_step) == (0, H)
    assert (r.predicted_steps, r.dispatched_steps, r.executed_steps) == (H, H, H)
    assert r.controller_events == [] and r.sampled_steps == [H] and r.terminal is False
    assert not (result.rejected or result.interrupted or result.terminal)
    assert arm.step == H and result.observation.step == H and not result.observation.images
    assert [s.step for s in result.steps] == [1, 2, 3, 4, 5]

    # Targets accumulate row on row from the observed pose; commands are float32.
    pose = obs.state.arms["arm"].ee_pose
    for row, rec in zip(rows, result.steps):
        pose = accumulate_pose(pose, row[:6])
        assert np.array_equal(rec.commands["arm"].pose, pose.astype(np.float32).astype(float))
        assert rec.commands["arm"].gripper == 0.5
    ledger = [{"step": s.step, "command": command_json(arm.spec, s.commands)} for s in result.steps]
    assert r.ledger_sha256 == ledger_sha256(ledger)
    assert r.last_submitted_command == ledger[-1]["command"]
    assert set(r.latest_tracking) == {"arm"}
    assert r.latest_tracking["arm"]["position_error_m"] < 0.005
    # The arm really moved: 5 cm along x.
    moved = arm.ee_pose()[:3] - obs.state.arms["arm"].ee_pose[:3]
    assert moved[0] == pytest.approx(0.05, abs=0.005)
    assert arm.gripper == 0.5
    doc = r.to_json()
    assert doc["executed_prediction_indices_inclusive"] == [0, 4] and doc["unexecuted_steps"] == 0


def test_max_steps_caps_dispatch(arm):
    result = Executor(arm, arm.spec, H).execute(chunk(moving_rows()), arm.observe(False), max_steps=2)
    r = result.receipt
    assert (r.predicted_steps, r.dispatched_steps, r.executed_steps) == (5, 2, 2)
    assert r.to_json()["unexecuted_steps"] == 3 and arm.step == 2


def test_should_stop_ends_the_chunk_and_sees_every_step(arm):
    seen = []

    def stop(step):
        seen.append(step)
        return step >= 3

    result = Executor(arm, arm.spec, H).execute(chunk(moving_rows()), arm.observe(False), should_stop=stop)
    assert seen == [1, 2, 3] and result.terminal and result.receipt.executed_steps == 3
    assert result.receipt.terminal is False  # only the episode loop's finalize marks a terminal receipt


def _scaled_target(receipt, row, factor):
    from roboicl_core.geometry import accumulate_pose

    pose = np.asarray(receipt.last_submitted_command["ee_pose"], float)
    return np.asarray(accumulate_pose(pose, factor * np.asarray(row[:6], float)), np.float32).astype(float)


def test_continuity_rejection_at_index_k_executes_exactly_k(arm):
    k = 2
    rows = moving_rows()
    rows[k] = [0, 0, 0, 0, 0, 1.0, 0.0]  # a 1 rad turn about world z in one step (bypassing parse_act)
    start = arm.observe(False)
    result = Executor(arm, arm.spec, H).execute(chunk(rows), start)
    r = result.receipt
    assert result.rejected and not result.interrupted
    assert r.executed_steps == k and r.end_step == k and arm.step == k
    assert result.observation.step == k
    (event,) = r.controller_events
    assert event.type == "action_rejected_ik_continuity"
    assert event.rejected_action_executed is False
    assert event.action_index == k and event.discarded_commands == H - k
    (v,) = event.violations
    assert v["arm"] == "arm" and v["joint"] in JOINTS and v["error"] == "joint_target_jump"
    assert v["max_current_delta_rad"] > 0.15 and v["limit_rad"] == 0.15
    # The receipt says what would pass: the row scaled by largest_admissible_scale executes, a
    # little more does not.
    scale = v["largest_admissible_scale"]
    assert 0.0 < scale < 0.5
    for factor, passes in ((scale, True), (min(1.0, scale + 0.05), False)):
        probe = Executor(arm, arm.spec, H)
        q = probe._check_ik(  # the same seed and observed joints as the refused row
            arm.solve_ik({"arm": _scaled_target(r, rows[k], factor)}, {"arm": result.steps[-1].joint_targets["arm"]}),
            arm.joint_state(), {"arm": result.steps[-1].joint_targets["arm"]})
        assert (not q[1]) is passes, (factor, q[1])
    # The rejected row changed nothing: its gripper 0.0 was not applied either.
    assert arm.gripper == 0.5
    doc = r.to_json()
    assert doc["unexecuted_steps"] == H - k and doc["executed_prediction_indices_inclusive"] == [0, k - 1]


def test_rejection_at_row_zero_is_a_zero_step_receipt(arm, monkeypatch):
    real = arm.solve_ik

    def jumpy(targets, seed):
        out = real(targets, seed)
        q = out["arm"].q.copy()
        q[2] += 0.3
        return {"arm": replace(out["arm"], q=q)}

    monkeypatch.setattr(arm, "solve_ik", jumpy)
    obs = arm.observe(False)
    result = Executor(arm, arm.spec, H).execute(chunk(moving_rows()), replace(obs, step=40))
    r = result.receipt
    assert (r.start_step, r.end_step, r.executed_steps, r.dispatched_steps) == (40, 40, 0, H)
    assert r.ledger_sha256 == hashlib.sha256(b"[]").hexdigest()
    assert r.last_submitted_command == {} and r.latest_tracking == {}
    (v,) = r.controller_events[0].violations
    assert v["joint"] == "j3" and 0.2 < v["max_current_delta_rad"] < 0.4
    assert r.controller_events[0].discarded_commands == H
    assert arm.step == 0 and result.observation.step == 40
    assert r.to_json()["executed_prediction_indices_inclusive"] == []


def test_continuity_is_checked_against_the_previous_target_too():
    arm = BlockedToyArm()
    q0 = arm.joint_state()["arm"]
    calls = []

    def alternating(targets, seed):
        calls.append(seed["arm"].copy())
        q = q0.copy()
        q[1] += 0.1 if len(calls) == 1 else -0.1  # 0.1 from observed each time, 0.2 between targets
        return {"arm": IKResult(q, True, 0.0, 0.0)}

    arm.solve_ik = alternating
    result = Executor(arm, arm.spec, H, tracking_guard=False).execute(chunk(moving_rows()), arm.observe(False))
    assert result.receipt.executed_steps == 1 and result.rejected
    (v,) = result.receipt.controller_events[0].violations
    assert v["joint"] == "j2"
    assert v["max_current_delta_rad"] == pytest.approx(0.1, abs=1e-3)
    assert v["max_previous_delta_rad"] == pytest.approx(0.2, abs=1e-9)
    # Step 1 was seeded from the observed joints, step 2 from the accepted step-1 target.
    assert np.allclose(calls[0], q0) and calls[1][1] == pytest.approx(q0[1] + 0.1)


def test_ik_failure_is_a_rejection_not_a_crash(arm):
    rows = moving_rows()
    rows[1] = [2.0, 0, 0, 0, 0, 0, 1]  # 2 m in one row: unreachable
    result = Executor(arm, arm.spec, H).execute(chunk(rows), arm.observe(False))
    assert result.rejected and result.receipt.executed_steps == 1
    (event,) = result.receipt.controller_events
    assert event.type == "action_rejected_unreachable" and event.action_index == 1
    assert event.discarded_commands == H - 1
    (v,) = event.violations
    assert v["error"] == "target_unreachable" and v["position_error_m"] > 0.5
    # The receipt names the closest point the arm can reach, which is much nearer than the target.
    reach = np.array(v["nearest_reachable_position_m"])
    target = arm.ee_pose()[:3] + [2.0, 0.0, 0.0]
    assert np.linalg.norm(reach - target) == pytest.approx(v["position_error_m"], abs=1e-3)


def test_malformed_ik_candidate_is_rejected(arm, monkeypatch):
    monkeypatch.setattr(arm, "solve_ik", lambda t, s: {"arm": IKResult(np.zeros(3), True, 0, 0)})
    result = Executor(arm, arm.spec, H).execute(chunk(moving_rows()), arm.observe(False))
    assert result.receipt.executed_steps == 0
    assert result.receipt.controller_events[0].violations[0]["error"] == "invalid_candidate"


def test_rejection_is_atomic_across_arms():
    dual = DualToy()
    rows = [[0.01, 0, 0, 0, 0, 0, 0.5] + [0.01, 0, 0, 0, 0, 0, 0.5] for _ in range(H)]
    rows[3][7:14] = [0, 0, 0, 0, 0, 1.0, 0.0]  # only the right arm's row 3 jumps
    ex = Executor(dual, dual.spec, H)
    result = ex.execute(chunk(rows), dual.observe())
    assert result.receipt.executed_steps == 3 and dual.applied == 3
    (v,) = result.receipt.controller_events[0].violations
    assert v["arm"] == "right"
    assert dual.left.gripper == 0.5 and dual.right.gripper == 0.5  # neither arm got row 3
    cmd = result.receipt.last_submitted_command
    assert list(cmd) == ["left_ee_pose", "left_ee_joint_state", "right_ee_pose", "right_ee_joint_state"]
    assert set(result.receipt.latest_tracking) == {"left", "right"}


def test_tracking_guard_interrupts_after_two_consecutive_large_residuals():
    arm = BlockedToyArm()
    ex = Executor(arm, arm.spec, H, tracking_position_m=0.015)
    result = ex.execute(chunk(moving_rows(dx=0.01, drz=0.0)), arm.observe(False))
    # residuals 1, 2, 3 cm: over the 1.5 cm limit at steps 2 and 3
    r = result.receipt
    assert result.interrupted and not result.rejected
    assert r.executed_steps == 3 and arm.step == 3
    assert [e.to_json() for e in r.controller_events] == [
        {
            "type": "chunk_interrupted_tracking_error",
            "discarded_commands": 2,
            "reason": "Two consecutive large arm target residuals; reobserve and replan.",
        }
    ]
    assert r.latest_tracking["arm"]["position_error_m"] == pytest.approx(0.03, abs=2e-3)


def test_tracking_guard_without_commands_left_adds_no_event():
    arm = BlockedToyArm()
    rows = moving_rows(h=3, dx=0.01, drz=0.0)
    result = Executor(arm, arm.spec, 3, tracking_position_m=0.015).execute(chunk(rows), arm.observe(False))
    assert result.receipt.executed_steps == 3 and result.receipt.controller_events == []
    assert not result.interrupted


def test_tracking_guard_can_be_disabled():
    arm = BlockedToyArm()
    ex = Executor(arm, arm.spec, H, tracking_guard=False, tracking_position_m=0.015)
    result = ex.execute(chunk(moving_rows(dx=0.006, drz=0.0)), arm.observe(False))
    assert result.receipt.executed_steps == H and not result.interrupted


def test_veto_rejects_with_zero_steps(arm):
    seen = {}

    def veto(c, context):
        seen["context"] = context
        return "the gripper would hit the fixture"

    obs = arm.observe(False)
    result = Executor(arm, arm.spec, H, before_act=veto).execute(chunk(moving_rows()), obs)
    r = result.receipt
    assert result.rejected and r.executed_steps == 0 and r.dispatched_steps == 0 and arm.step == 0
    assert [e.to_json() for e in r.controller_events] == [
        {"type": "action_vetoed", "rejected_action_executed": False,
         "reason": "the gripper would hit the fixture"}
    ]
    context = seen["context"]
    assert context.step == 0 and context.spec is arm.spec and context.state is obs.state
    ok = Executor(arm, arm.spec, H, before_act=lambda c, ctx: None).execute(chunk(moving_rows()), obs)
    assert ok.receipt.executed_steps == H


def test_workspace_box_rejects_targets_outside(arm):
    x0 = arm.ee_pose()[0]
    spec = replace(arm.spec, workspace_low=(-1.0, -1.0, 0.0), workspace_high=(x0 + 0.025, 1.0, 1.0))
    result = Executor(arm, spec, H).execute(chunk(moving_rows()), arm.observe(False))
    assert result.receipt.executed_steps == 2 and result.rejected
    event = result.receipt.controller_events[0]
    assert event.type == "action_rejected_workspace" and event.action_index == 2
    v = event.violations[0]
    assert v["error"] == "target_outside_workspace"
    # The nearest admissible target is the refused one clipped into the box.
    assert v["nearest_admissible_position_m"][0] == pytest.approx(x0 + 0.025, abs=1e-6)
    assert v["nearest_admissible_position_m"][1:] == v["target_position_m"][1:]


def test_safety_hold_repeats_the_last_steps_targets_and_the_grippers(arm):
    ex = Executor(arm, arm.spec, H)
    moved = ex.execute(chunk(moving_rows(gripper=0.25)), arm.observe(False))
    obs = moved.observation
    q_before = arm.joint_state()["arm"]
    result = ex.safety_hold(obs, reason="two corrections failed")
    r = result.receipt
    assert (r.start_step, r.end_step, r.executed_steps) == (H, H + 1, 1)
    assert r.controller_events[0].type == "local_safety_hold"
    assert r.controller_events[0].reason == "two corrections failed"
    (rec,) = result.steps
    # the arm is on its way to the last step's targets: the hold repeats them instead of chasing it
    assert np.array_equal(rec.joint_targets["arm"], moved.steps[-1].joint_targets["arm"])
    assert np.array_equal(rec.commands["arm"].pose, moved.steps[-1].commands["arm"].pose)
    assert rec.commands["arm"].gripper == 0.25 and arm.gripper == 0.25
    assert arm.step == H + 1 and result.observation.step == H + 1
    assert np.abs(arm.joint_state()["arm"] - q_before).max() < 0.01
    ledger = [{"step": H + 1, "command": command_json(arm.spec, rec.commands)}]
    assert r.ledger_sha256 == ledger_sha256(ledger)
    assert r.latest_tracking["arm"]["max_joint_error_rad"] < 0.01


def test_expert_plan_is_valid_and_reaches_the_target(arm):
    obs = arm.reset(REACH_TASK, layout=3, seed=0)
    assert obs.images["front"].shape == (48, 64, 3) and obs.step == 0
    assert set(arm.calibration()) == {"front"}
    expert = arm.expert()
    ex = Executor(arm, arm.spec, H)
    for _ in range(8):
        rows = expert.plan(H)
        parsed = parse_act(act(rows.tolist()), arm.spec, H, obs.step)
        assert isinstance(parsed, ActionChunk)
        result = ex.execute(parsed, obs, should_stop=lambda s: arm.progress().success)
        assert not result.rejected
        obs = result.observation
        if result.terminal:
            break
    progress = arm.progress()
    assert progress.success and progress.score == 100 and progress.stages == ("reached",)


def test_a_safety_hold_with_no_step_of_its_own_holds_the_observed_joints(arm):
    obs = arm.observe(False)
    Executor(arm, arm.spec, H).execute(chunk(moving_rows()), obs)
    q_before = arm.joint_state()["arm"]
    # a fresh executor (a new episode) has run no step to this observation: it holds what it observes
    (rec,) = Executor(arm, arm.spec, H).safety_hold(arm.observe(False)).steps
    assert np.array_equal(rec.joint_targets["arm"], q_before)
