import hashlib
import json

import numpy as np
import pytest

from roboicl_core.demos import TrainBlock, TrainObservation, build_train_bundle, train_call_id
from roboicl_core.geometry import accumulate_pose
from roboicl_core.images import ImageCache, decode_jpeg
from roboicl_core.types import TrajectoryGap
from roboicl_core.windows import (
    WindowSelectionError,
    gripper_events,
    select_windows,
    select_windows_gripper_events,
    select_windows_terminal_fallback,
    uniform_targets,
    valid_starts,
)
from tests.support import icl_helpers as h


def mask(n_starts, invalid=()):
    m = np.ones(n_starts, bool)
    for s in invalid:
        m[s] = False
    return m


# ---- selection rule -----------------------------------------------------------------------------


def test_all_valid_reproduces_locked_swap_t_starts():
    assert select_windows(272, 5, 12) == [0, 24, 48, 73, 97, 121, 145, 169, 193, 218, 242, 266]


def test_cover_blocks_locked_starts_with_an_invalid_stretch():
    n, H = 555, 15
    assert select_windows(n, H, 12) == [49 * i for i in range(12)]
    # The locked list has 432 where the uniform target is 441: starts 433..450 are invalid there.
    valid = mask(n - H, range(433, 451))
    assert select_windows(n, H, 12, valid) == [0, 49, 98, 147, 196, 245, 294, 343, 392, 432, 490, 539]


def test_targets_round_half_to_even():
    assert uniform_targets(10, 5) == [0, 2, 5, 8, 10]  # 2.5 -> 2, 7.5 -> 8
    assert uniform_targets(6, 5) == [0, 2, 3, 4, 6]  # 1.5 -> 2, 4.5 -> 4


def test_distance_ties_go_to_the_earlier_frame():
    n, H = 61, 5  # last start 55, J=3: target 28 (55/2 = 27.5 -> 28)
    valid = mask(n - H, range(26, 31))
    assert select_windows(n, H, 3, valid)[1] == 25  # 25 and 31 are both 3 away


def test_greedy_respects_feasibility_interval():
    n, H = 61, 10  # last start 50; J=4 targets 0, 17, 33, 50
    valid = mask(n - H)
    valid[10:29] = False  # window 1 must take a start >= 29 ...
    starts = select_windows(n, H, 4, valid)
    # ... so window 2 (target 33) can only take 39 or 40, the interval [s1+H, last-H]
    assert starts == [0, 29, 39, 50]
    assert all(b - a >= H for a, b in zip(starts, starts[1:]))


def test_clear_errors_name_the_numbers():
    with pytest.raises(WindowSelectionError, match=r"N=50.*H=15.*J=12"):
        select_windows(50, 15, 12)
    with pytest.raises(WindowSelectionError, match="first window"):
        select_windows(272, 5, 12, mask(267, [0]))
    with pytest.raises(WindowSelectionError, match="set window_method=terminal_fallback"):
        select_windows(272, 5, 12, mask(267, [266]))
    bad = mask(267)
    bad[5:217] = False
    with pytest.raises(WindowSelectionError, match=r"window 1 of J=12.*\[5, 216\]"):
        select_windows(272, 5, 12, bad)
    with pytest.raises(WindowSelectionError, match="J must be >= 2"):
        select_windows(272, 5, 1)
    with pytest.raises(ValueError, match="one per start"):
        select_windows(272, 5, 12, np.ones(10, bool))


def test_terminal_fallback_tic_tac_toe_and_stacking_toy():
    n, H = 883, 15  # the locked tic-tac-toe list ends at 852, terminal 882
    valid = mask(n - H, range(853, n - H))
    with pytest.raises(WindowSelectionError):
        select_windows(n, H, 12, valid)
    starts = select_windows_terminal_fallback(n, H, 12, valid)
    assert starts[0] == 0 and starts[-1] == 852 and len(starts) == 12
    assert (n - 1) - (starts[-1] + H) == 15  # the 15-frame terminal gap
    n, H = 887, 20
    starts = select_windows_terminal_fallback(n, H, 12, mask(n - H, range(849, n - H)))
    assert starts[-1] == 848 and (n - 1) - (starts[-1] + H) == 18
    assert select_windows_terminal_fallback(272, 5, 12) == select_windows(272, 5, 12)


def test_valid_starts_uses_norm_bounds_of_every_arm():
    spec = h.bimanual_spec()
    acts = np.zeros((40, 14))
    acts[10, 7:10] = [0.02, 0.02, 0.0]  # right arm: 0.028 m, inside
    acts[20, 10:13] = [0.0, 0.0, 0.16]  # right arm rotation 0.16 > 0.15
    v = valid_starts(acts, spec, 5)
    assert v.shape == (36,)
    assert v[10] and not any(v[16:21]) and v[15] and v[21]
    assert valid_starts(acts, spec.with_bounds(max_rotation_rad=0.21), 5).all()
    acts[30, 0] = np.nan
    assert not valid_starts(acts, spec, 5)[30]


def test_gripper_events_and_heuristic():
    g = np.ones((199, 2))
    g[50:120, 0] = 0.0  # left closes at 50, opens at 120
    g[60:62, 1] = 0.2  # right: a short close at 60 merges with the event at 50 (< H apart)
    assert gripper_events(g) == [50, 60, 62, 120]
    starts = select_windows_gripper_events(g, 15, 5)
    assert starts[0] == 0 and starts[-1] == 199 - 15
    assert 50 - 7 in starts and 120 - 7 in starts  # events mid-window
    assert len(starts) == 5 and all(b - a >= 15 for a, b in zip(starts, starts[1:]))
    # no events at all: the uniform targets
    assert select_windows_gripper_events(np.ones((199, 1)), 15, 5) == select_windows(200, 15, 5)


# ---- TRAIN bundle -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bundle():
    spec = h.bimanual_spec()
    trajs = [
        h.trajectory(spec, 80, source_id="sha-A", seed=1, bad_rows=[33]),
        h.trajectory(spec, 70, source_id="sha-B", seed=2),
    ]
    return spec, trajs, build_train_bundle(trajs, spec, 5, 4)


def test_bundle_starts_call_ids_and_rows(bundle):
    spec, trajs, b = bundle
    ep = b.episodes[0]
    valid = valid_starts(trajs[0].actions, spec, 5)
    assert list(ep.starts) == select_windows(80, 5, 4, valid)
    assert not any(29 <= s <= 33 for s in ep.starts)
    eid = hashlib.sha256(b"sha-A").hexdigest()[:16]
    assert ep.episode_id == eid
    for k, blk in enumerate(ep.blocks):
        assert blk.call_id == f"train_{eid}_{k}_{blk.start}" == train_call_id("sha-A", k, blk.start)
        expected = np.round(trajs[0].actions[blk.start : blk.start + 5], 6)
        assert np.array_equal(np.array(blk.rows), expected)
        args = json.loads(blk.arguments)
        assert args == {"actions": expected.tolist(), "execution_note": ""}
    assert b.provenance["episodes"][0]["selected_starts"] == list(ep.starts)
    assert b.provenance["episodes"][1]["source_id"] == "sha-B"


def test_synthetic_receipt_fields_and_ledger(bundle):
    spec, trajs, b = bundle
    blk = b.episodes[0].blocks[1]
    r = blk.receipt
    assert list(r) == [
        "source", "executed_step_interval", "predicted_steps", "dispatched_steps", "executed_steps",
        "unexecuted_steps", "executed_prediction_indices_inclusive", "executed_command_ledger_sha256",
        "last_submitted_command", "latest_tracking", "result_state", "controller_events", "sampled_steps",
        "terminal", "success",
    ]
    s, e = blk.start, blk.end
    assert r["source"] == "TRAIN" and r["executed_step_interval"] == [s, e]
    assert r["predicted_steps"] == r["dispatched_steps"] == r["executed_steps"] == 5
    assert r["executed_prediction_indices_inclusive"] == [0, 4] and r["sampled_steps"] == [s, e]
    assert r["controller_events"] is None and r["terminal"] is None and r["success"] is None
    assert r["result_state"] == trajs[0].states[e].to_json(spec)
    # independent recomputation of the ledger over accumulated absolute float32 targets, 6 decimals
    poses = {a.name: trajs[0].states[s].arms[a.name].ee_pose for a in spec.arms}
    ledger = []
    for i, row in enumerate(np.array(blk.rows)):
        cmd = {}
        for k, a in enumerate(spec.arms):
            poses[a.name] = accumulate_pose(poses[a.name], row[7 * k : 7 * k + 6])
            cmd[f"{a.state_prefix}ee_pose"] = [round(float(v), 6) for v in np.float32(poses[a.name])]
            cmd[f"{a.state_prefix}ee_joint_state"] = [round(float(np.float32(row[7 * k + 6])), 6)]
        ledger.append({"step": s + i + 1, "command": cmd})
    assert r["executed_command_ledger_sha256"] == hashlib.sha256(json.dumps(ledger, sort_keys=True).encode()).hexdigest()
    assert r["last_submitted_command"] == ledger[-1]["command"]
    assert set(r["latest_tracking"]) == {"left", "right"}
    assert r["latest_tracking"]["left"]["position_error_m"] < 1e-4  # states follow the recorded rows


def test_gaps_episode_boundary_and_end_of_example(bundle):
    spec, trajs, b = bundle
    records = list(b.records())
    boundary = [r for r in records if isinstance(r, TrajectoryGap) and r.reason == "episode_boundary"]
    assert len(boundary) == 1 and boundary[0].to_json()["omitted_action_interval"] == [None, None]
    ep = b.episodes[0]
    recs = ep.records
    assert isinstance(recs[0], TrainObservation) and recs[0].step == 0
    assert isinstance(recs[1], TrainBlock)
    interior = [r for r in recs if isinstance(r, TrajectoryGap)]
    assert [(g.start, g.end) for g in interior] == [
        (blk.end, nxt.start) for blk, nxt in zip(ep.blocks, ep.blocks[1:]) if nxt.start > blk.end
    ]
    assert all(g.source == "TRAIN" and g.reason == "unshown" and g.episode_id == ep.episode_id for g in interior)
    last = recs[-1]
    assert isinstance(last, TrainObservation) and last.step == 79 and last.end_of_example
    assert not ep.terminal_gap
    assert sum(isinstance(r, TrainObservation) and r.end_of_example for r in recs) == 1
    assert b.image_count == 2 * 2 * 4 and b.terminal_images == 0


def test_train_images_follow_the_live_path(bundle):
    spec, trajs, b = bundle
    obs = b.episodes[1].records[0]
    decoded = {c.name: decode_jpeg(trajs[1].frames[c.name][0]) for c in spec.cameras}
    assert obs.image.jpeg == ImageCache().encode(decoded, spec).jpeg
    assert obs.image.sha256 == hashlib.sha256(obs.image.jpeg).hexdigest()


def test_terminal_fallback_keeps_terminal_observation_behind_a_gap():
    spec = h.bimanual_spec()
    traj = h.trajectory(spec, 60, source_id="tail", bad_rows=[54])  # last window [54, 59) invalid
    with pytest.raises(WindowSelectionError, match="'tail'.*set window_method=terminal_fallback"):
        build_train_bundle([traj], spec, 5, 4)
    b = build_train_bundle([traj], spec, 5, 4, method="terminal_fallback")
    ep = b.episodes[0]
    assert ep.starts[-1] == 49 and ep.terminal_gap and b.terminal_images == 1
    gap, term = ep.records[-2], ep.records[-1]
    assert isinstance(gap, TrajectoryGap) and (gap.start, gap.end) == (54, 59)
    assert isinstance(term, TrainObservation) and term.step == 59 and term.end_of_example
    result = ep.records[-3]
    assert isinstance(result, TrainObservation) and result.step == 54 and not result.end_of_example
    assert b.image_count == 2 * 4 + 1


def test_franka_bundle_and_gripper_method():
    spec = h.franka_spec()
    traj = h.trajectory(spec, 90, source_id="franka-0")
    b = build_train_bundle([traj], spec, 5, 5, method="gripper_events")
    assert b.episodes[0].blocks[0].receipt["last_submitted_command"].keys() == {"ee_pose", "ee_joint_state"}
    assert 44 - 2 in b.episodes[0].starts  # gripper opens->closes at row 44


def test_rows_are_never_clipped_and_contract_violations_raise():
    spec = h.bimanual_spec()
    traj = h.trajectory(spec, 40, source_id="grip")
    traj.actions[3, 6] = 1.2
    with pytest.raises(ValueError, match="gripper to 1.2.*outside \\[0, 1\\]"):
        build_train_bundle([traj], spec, 5, 3)
    short = h.trajectory(spec, 12, source_id="short")
    with pytest.raises(WindowSelectionError, match="'short'.*N=12"):
        build_train_bundle([short], spec, 5, 3)
    broken = h.trajectory(spec, 20, source_id="frames")
    broken.frames["cam_head"] = broken.frames["cam_head"][:-1]
    with pytest.raises(ValueError, match="cam_head.*19 frames, expected 20"):
        build_train_bundle([broken], spec, 5, 2)
    with pytest.raises(ValueError, match="distinct sources"):
        build_train_bundle([traj, traj], spec, 5, 3)


def test_a_demonstration_with_a_non_finite_number_is_refused_by_row():
    import dataclasses

    from roboicl_core.demos import DemonstrationError
    from roboicl_core.types import ArmState, RobotState
    from tests.support import icl_helpers as helpers

    spec = helpers.franka_spec(width=32, height=24)
    traj = helpers.trajectory(spec, 6, source_id="nan-demo")
    traj.check(spec)
    actions = [list(row) for row in traj.actions]
    actions[2][1] = float("nan")
    with pytest.raises(DemonstrationError, match="'nan-demo': action row 2 holds a non-finite"):
        dataclasses.replace(traj, actions=actions).check(spec)
    arm = spec.arm_names[0]
    bad = traj.states[4].arms[arm]
    states = list(traj.states)
    states[4] = RobotState({arm: ArmState(bad.joints, bad.gripper, np.r_[np.inf, bad.ee_pose[1:]])})
    with pytest.raises(DemonstrationError, match=f"state of arm '{arm}' at row 4 holds a non-finite"):
        dataclasses.replace(traj, states=states).check(spec)
