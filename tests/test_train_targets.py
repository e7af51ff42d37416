"""TRAIN rows rebuilt from recorded absolute targets reproduce those targets when accumulated."""

from __future__ import annotations

import numpy as np

from roboicl_core.demos import TrainBlock, Trajectory, build_train_bundle, window_rows, window_valid_mask
from roboicl_core.geometry import accumulate_pose
from roboicl_core.images import encode_jpeg
from roboicl_core.types import ArmCommand, ArmSpec, ArmState, CameraSpec, EmbodimentSpec, RobotState

SPEC = EmbodimentSpec("t", "test arm", (ArmSpec("arm", ("j",) * 6, "ee"),), (CameraSpec("c", 8, 6),))


def trajectory(n=40, seed=0, lag=0.3):
    rng = np.random.default_rng(seed)
    pose = np.array([0.4, 0.0, 0.3, 1, 0, 0, 0.0])
    states, targets = [], []
    target = pose.copy()
    for f in range(n):
        states.append(RobotState({"arm": ArmState(np.zeros(6), 1.0, pose.copy())}))
        if f == n - 1:
            break
        delta = np.r_[rng.normal(scale=0.008, size=3), rng.normal(scale=0.03, size=3)]
        target = accumulate_pose(target, delta)
        targets.append({"arm": ArmCommand(target.copy(), float(f < n // 2))})
        # the robot lags behind its target, as a real controller does
        pose = pose + (1 - lag) * (target - pose)
        pose[3:] /= np.linalg.norm(pose[3:])
    frame = encode_jpeg(np.zeros((6, 8, 3), np.uint8))
    return Trajectory("src", "task", "t", states, np.zeros((n - 1, 7)), targets, {"c": [frame] * n},
                      {}, 0, 0, True, {})


def test_window_rows_accumulate_to_the_recorded_targets():
    traj = trajectory()
    for s in (0, 7, 20):
        rows = window_rows(traj, SPEC, s, 5)
        pose = traj.states[s].arms["arm"].ee_pose
        for i, row in enumerate(rows):
            pose = accumulate_pose(pose, row[:6])
            assert np.allclose(pose, traj.targets[s + i]["arm"].pose, atol=1e-9)
            assert row[6] == traj.targets[s + i]["arm"].gripper


def test_bundle_uses_target_rows_and_checks_them():
    traj = trajectory()
    mask = window_valid_mask(traj, SPEC, 5)
    assert mask.shape == (40 - 5,) and mask.all()
    bundle = build_train_bundle([traj], SPEC, 5, 4)
    episode = bundle.episodes[0]
    assert episode.starts[0] == 0 and episode.starts[-1] == 40 - 1 - 5
    blocks = [r for r in episode.records if isinstance(r, TrainBlock)]
    assert [b.start for b in blocks] == list(episode.starts)
    for b in blocks:
        assert np.allclose(np.array(b.rows), np.round(window_rows(traj, SPEC, b.start, 5), 6))
