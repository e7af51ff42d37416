"""robomimic and LeRobot imports: the tests write small datasets in each format themselves (h5py,
pyarrow parquet, ffmpeg mp4) from one synthetic demonstration with known absolute targets, and check
that each import gives back the rows and targets our own store holds for it."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from roboicl_core.demo_import import (
    DemoImportError,
    LeRobotSource,
    RobomimicSource,
    orientation_to_quat,
    parse_selector,
)
from roboicl_core.demo_store import SOURCES, DemoStore
from roboicl_core.demos import Trajectory, build_train_bundle
from roboicl_core.geometry import (
    accumulate_pose,
    pose_delta,
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_to_mat,
    rotvec_from_quat,
)
from roboicl_core.images import decode_jpeg, encode_jpeg
from roboicl_core.types import ArmCommand, ArmSpec, ArmState, CameraSpec, EmbodimentSpec, RobotState
from tests.support import icl_helpers as h

W, HT = 64, 48
N = 12
FPS = 25
SPEC = EmbodimentSpec(
    name="tiny_panda",
    description="One 7-joint arm at a table.",
    arms=(ArmSpec("arm", tuple(f"joint{i}" for i in range(1, 8)), "grip_site"),),
    cameras=(CameraSpec("front", W, HT, "front view"), CameraSpec("wrist", W, HT, "wrist")),
    control_hz=FPS,
    head_camera="front",
)
BASE = np.r_[-0.56, 0.1, 0.912, quat_from_rotvec([0.0, 0.0, 0.3])]  # robot base pose in the world
ROBOMIMIC_CAMERAS = {"front": "obs/agentview_image", "wrist": "obs/robot0_eye_in_hand_image"}


def scene(f: int, cam: int, seed: int) -> np.ndarray:
    """A smooth frame (video codecs keep it nearly intact) with a blob that moves over time; each
    demonstration has its own colours, so a frame read from the wrong episode is caught."""
    yy, xx = np.mgrid[0:HT, 0:W].astype(float)
    blob = 90.0 * np.exp(-((xx - 8 - 4 * f) ** 2 + (yy - 20 - 10 * cam) ** 2) / 80.0)
    rgb = np.stack([20 + 2 * xx + 30 * seed + 20 * cam, 20 + yy + 15 * f, 60 + blob], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def raw(seed: int) -> dict[str, list[np.ndarray]]:
    """The raw camera frames of synthetic demonstration ``seed`` (the writers store these pixels)."""
    return {cam: [scene(f, i, seed) for f in range(N)] for i, cam in enumerate(SPEC.camera_names)}


def synthetic(seed: int = 0, n: int = N) -> Trajectory:
    """Known rows and absolute targets (float32, as the executor dispatches them); the arm then
    tracks each target with a small error, so the next observed pose is *not* the target."""
    rng = np.random.default_rng(seed)
    pose = np.r_[0.1, -0.05 + 0.02 * seed, 1.0, quat_from_rotvec(rng.normal(size=3) * 0.4)]
    states, rows, targets = [], [], []
    for f in range(n):
        grip_prev = 1.0 if f == 0 else rows[-1][6]
        joints = np.linspace(-0.5, 0.5, 7) + 0.01 * f + seed
        states.append(RobotState({"arm": ArmState(joints, grip_prev, pose)}))
        if f == n - 1:
            break
        row = np.r_[rng.uniform(-1, 1, 3) * 0.01, rng.uniform(-1, 1, 3) * 0.05, 0.0 if f >= n // 2 else 1.0]
        row = np.round(row, 6)
        target = np.asarray(accumulate_pose(pose, row[:6]), dtype=np.float32).astype(float)
        rows.append(row)
        targets.append({"arm": ArmCommand(target, float(row[6]))})
        miss = np.r_[rng.normal(size=3) * 1e-3, quat_from_rotvec(rng.normal(size=3) * 5e-3)]
        pose = np.r_[target[:3] + miss[:3], quat_mul(miss[3:], target[3:])]
    frames = {cam: [encode_jpeg(img) for img in seq[:n]] for cam, seq in raw(seed).items()}
    return Trajectory(
        source_id=f"synthetic-{seed}", task="lift", embodiment=SPEC.name, states=states,
        actions=np.array(rows), targets=targets, frames=frames,
        calibration={"front": h.calibration("front", W, HT)}, layout=seed, seed=seed,
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two synthetic demonstrations as our store returns them (the recorder's side)."""
    store = DemoStore(tmp_path_factory.mktemp("store"))
    for k in range(2):
        store.append(synthetic(k), SPEC)
    return store.load(SPEC.name, "lift", SPEC)


def ee(traj: Trajectory) -> np.ndarray:
    return np.array([s.arms["arm"].ee_pose for s in traj.states])


def joints(traj: Trajectory) -> np.ndarray:
    return np.array([s.arms["arm"].joints for s in traj.states])


def target_poses(traj: Trajectory) -> np.ndarray:
    return np.array([t["arm"].pose for t in traj.targets])


def same_orientation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion rows compared up to sign (q and -q are one rotation)."""
    return np.where(np.sum(a * b, axis=1, keepdims=True) < 0, -a, a)


def assert_matches(imported: Trajectory, stored: Trajectory, *, exact_frames: set[str] = frozenset(),
                   frame_tol: float = 3.0) -> None:
    imported.check(SPEC)
    assert imported.num_frames == stored.num_frames
    np.testing.assert_allclose(imported.actions, stored.actions, atol=1e-6, rtol=0)
    got, want = target_poses(imported), target_poses(stored)
    np.testing.assert_allclose(got[:, :3], want[:, :3], atol=1e-6, rtol=0)
    np.testing.assert_allclose(same_orientation(got[:, 3:], want[:, 3:]), want[:, 3:], atol=1e-6, rtol=0)
    np.testing.assert_allclose([t["arm"].gripper for t in imported.targets],
                               [t["arm"].gripper for t in stored.targets], atol=1e-6, rtol=0)
    np.testing.assert_allclose(ee(imported)[:, :3], ee(stored)[:, :3], atol=1e-6, rtol=0)
    np.testing.assert_allclose(same_orientation(ee(imported)[:, 3:], ee(stored)[:, 3:]), ee(stored)[:, 3:],
                               atol=1e-6, rtol=0)
    np.testing.assert_allclose(joints(imported), joints(stored), atol=1e-6, rtol=0)
    np.testing.assert_allclose([s.arms["arm"].gripper for s in imported.states],
                               [s.arms["arm"].gripper for s in stored.states], atol=1e-6, rtol=0)
    for cam in SPEC.camera_names:
        if cam in exact_frames:
            assert imported.frames[cam] == stored.frames[cam]
            continue
        for a, b in zip(imported.frames[cam], stored.frames[cam]):
            diff = np.abs(decode_jpeg(a).astype(float) - decode_jpeg(b).astype(float)).mean()
            assert diff < frame_tol, f"{cam}: mean abs pixel difference {diff:.2f}"


# --------------------------------------------------------------------------------------------------
# robomimic writer (robosuite conventions: xyzw quaternions, gripper -1 open / +1 closed, frames
# upside down, absolute targets as position + axis-angle)
# --------------------------------------------------------------------------------------------------


def xyzw(q):
    return np.asarray(q)[..., [1, 2, 3, 0]]


def in_base(pose: np.ndarray) -> np.ndarray:
    """A world pose in the robot base frame ``BASE``."""
    inv = quat_conj(BASE[3:])
    return np.r_[quat_to_mat(inv) @ (pose[:3] - BASE[:3]), quat_mul(inv, pose[3:])]


def write_robomimic(path: Path, trajs, *, mode: str, next_obs: bool) -> None:
    """``mode``: ``action_dict`` (delta controller + robomimic's absolute action dict),
    ``absolute_base`` (robosuite 1.5 absolute controller in the base frame), or ``delta``."""
    if mode == "absolute_base":
        controller = {"type": "BASIC", "body_parts": {"right": {"type": "OSC_POSE", "input_type": "absolute",
                                                                "input_ref_frame": "base"}}}
    else:
        controller = {"type": "OSC_POSE", "control_delta": True}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {
            "robots": ["Panda"], "controller_configs": controller, "control_freq": FPS}})
        names = []
        for k, t in enumerate(trajs):
            n = t.num_frames
            # Without next_obs a demo stores N observations and N actions; the last one is a hold.
            m = n - 1 if next_obs else n
            poses = ee(t)
            goal = np.vstack([target_poses(t), poses[-1:]])[:m]
            grip = np.r_[t.actions[:, 6], t.actions[-1, 6]][:m]
            a_grip = 1.0 - 2.0 * grip
            if mode == "absolute_base":
                local = np.array([in_base(p) for p in goal])
                rotvecs = [rotvec_from_quat(q) for q in local[:, 3:]]
                actions = np.hstack([local[:, :3], rotvecs, a_grip[:, None]])
            else:
                # robosuite's delta actions are scaled and in the base frame: nothing an importer may trust.
                scale = np.r_[[0.05] * 3, [0.5] * 3]
                delta = np.array([pose_delta(poses[min(i, n - 2)], goal[i]) for i in range(m)]) / scale
                actions = np.hstack([np.clip(delta, -1, 1), a_grip[:, None]])
            g = data.create_group(f"demo_{k}")
            g.attrs["num_samples"] = m
            g.create_dataset("actions", data=actions)
            if mode == "action_dict":
                ad = g.create_group("action_dict")
                ad.create_dataset("abs_pos", data=goal[:, :3].astype(np.float32))
                ad.create_dataset("abs_rot_axis_angle", data=[rotvec_from_quat(q) for q in goal[:, 3:]])
                ad.create_dataset("gripper", data=a_grip[:, None])
            frames = raw(t.seed)
            images = {key: np.stack([img[::-1] for img in frames[cam]])
                      for cam, key in ROBOMIMIC_CAMERAS.items()}
            fingers = np.stack([0.04 * np.r_[1.0, grip][:n], -0.04 * np.r_[1.0, grip][:n]], axis=1)
            obs_all = {
                "obs/robot0_eef_pos": poses[:, :3],
                "obs/robot0_eef_quat": xyzw(poses[:, 3:]),
                "obs/robot0_joint_pos": joints(t),
                "obs/robot0_gripper_qpos": fingers,
                "obs/robot0_base_pos": np.tile(BASE[:3], (n, 1)),
                "obs/robot0_base_quat": np.tile(xyzw(BASE[3:]), (n, 1)),
                **images,
            }
            for key, arr in obs_all.items():
                g.create_dataset(key, data=arr[:m])
                if next_obs:
                    g.create_dataset("next_" + key, data=arr[1 : m + 1])
            names.append(f"demo_{k}")
        f.create_dataset("mask/train", data=np.array(names[::-1], dtype="S"))


@pytest.mark.parametrize(("mode", "next_obs"), [("action_dict", True), ("absolute_base", False)])
def test_robomimic_absolute_targets_give_the_recorded_rows(tmp_path, demos, mode, next_obs):
    path = tmp_path / "lift.hdf5"
    write_robomimic(path, demos, mode=mode, next_obs=next_obs)
    source = RobomimicSource(str(path), SPEC, task="lift", cameras=ROBOMIMIC_CAMERAS)
    imported = list(source.trajectories())
    assert len(imported) == 2
    for got, want in zip(imported, demos):
        # robomimic frames are raw pixels, so upright re-encoding gives the store's JPEG bytes exactly.
        assert_matches(got, want, exact_frames={"front", "wrist"})
        assert got.meta["targets"] == {"arm": "absolute"} and got.meta["next_obs"] is next_obs
        assert got.calibration == {}
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert [t.source_id for t in imported] == [
        hashlib.sha256(f"{digest}/demo_{k}".encode()).hexdigest() for k in range(2)
    ]
    bundle = build_train_bundle(imported, SPEC, 3, 2)
    assert bundle.shots == 2 and bundle.image_count == 8


def test_robomimic_delta_actions_take_the_next_observed_pose(tmp_path, demos):
    path = tmp_path / "lift_delta.hdf5"
    write_robomimic(path, demos, mode="delta", next_obs=True)
    (got,) = RobomimicSource(str(path), SPEC, task="lift", cameras=ROBOMIMIC_CAMERAS, count=1).trajectories()
    want = demos[0]
    poses = ee(want)
    expected = np.array([pose_delta(poses[f], poses[f + 1]) for f in range(N - 1)])
    np.testing.assert_allclose(got.actions[:, :6], expected, atol=1e-9)
    np.testing.assert_array_equal(got.actions[:, 6], want.actions[:, 6])
    np.testing.assert_allclose(target_poses(got)[:, :3], poses[1:, :3], atol=1e-12)
    assert got.meta["targets"] == {"arm": "next_observation"}
    # The tracking error is what separates the two readings of one demonstration.
    assert np.abs(got.actions - want.actions).max() > 1e-4
    with pytest.raises(DemoImportError, match="targets='next_observation'"):
        next(RobomimicSource(str(path), SPEC, cameras=ROBOMIMIC_CAMERAS, targets="absolute").trajectories())


def test_robomimic_selection_and_clear_errors(tmp_path, demos):
    path = tmp_path / "lift.hdf5"
    write_robomimic(path, demos, mode="action_dict", next_obs=True)
    masked = RobomimicSource(str(path), SPEC, cameras=ROBOMIMIC_CAMERAS, filter_key="train")
    assert [(t.meta["demo"], t.layout) for t in masked.trajectories()] == [("demo_1", 1), ("demo_0", 0)]
    assert next(masked.trajectories()).task == "Lift"  # env_name when no task is given
    with pytest.raises(DemoImportError, match=r"no 'obs/front_image' \(its obs keys: .*agentview_image"):
        next(RobomimicSource(str(path), SPEC).trajectories())
    with pytest.raises(DemoImportError, match="holds 2 demonstrations, 3 requested"):
        next(RobomimicSource(str(path), SPEC, cameras=ROBOMIMIC_CAMERAS, count=3).trajectories())
    bad_joints = {"arm": {"joints": "obs/robot0_joint_pos[0:6]"}}
    with pytest.raises(DemoImportError, match="6 joint columns but 'tiny_panda' names 7 joints"):
        next(RobomimicSource(str(path), SPEC, cameras=ROBOMIMIC_CAMERAS, arms=bad_joints).trajectories())
    with pytest.raises(DemoImportError, match="no robomimic file"):
        next(RobomimicSource(str(tmp_path / "missing.hdf5"), SPEC).trajectories())
    source = SOURCES["robomimic"](path=str(path), spec=SPEC, cameras=ROBOMIMIC_CAMERAS)
    assert isinstance(source, RobomimicSource) and source.name == "robomimic"


# --------------------------------------------------------------------------------------------------
# LeRobot writer (v2.1: a parquet file and an mp4 per episode; v3.0: episodes packed into one file)
# --------------------------------------------------------------------------------------------------

GRIP_OPEN_M = 0.08  # the dataset stores the commanded finger opening in metres
LEROBOT_ARMS = {
    "arm": {
        "ee_position": "observation.state[0:3]",
        "ee_orientation": "observation.state[3:7]",
        "orientation_format": "quat_xyzw",
        "joints": "observation.state[7:14]",
        "target_position": "action[0:3]",
        "target_orientation": "action[3:6]",
        "target_orientation_format": "rotvec",
        "gripper": "action[6]",
        "gripper_open": GRIP_OPEN_M,
        "gripper_closed": 0.0,
    }
}


def write_mp4(path: Path, frames) -> None:
    import imageio_ffmpeg

    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio_ffmpeg.write_frames(str(path), (W, HT), fps=FPS, codec="libx264", pix_fmt_out="yuv420p",
                                         quality=None, output_params=["-crf", "10", "-g", "4"],
                                         macro_block_size=16)
    writer.send(None)
    for img in frames:
        writer.send(np.ascontiguousarray(img))
    writer.close()


def lerobot_table(t: Trajectory, episode: int, start: int, *, png_wrist: bool):
    import cv2
    import pyarrow as pa

    poses = ee(t)
    goal = np.vstack([target_poses(t), poses[-1:]])  # the last frame's action: hold still
    grip = np.r_[t.actions[:, 6], t.actions[-1, 6]]
    state = np.hstack([poses[:, :3], xyzw(poses[:, 3:]), joints(t)]).astype(np.float32)
    action = np.hstack([goal[:, :3], [rotvec_from_quat(q) for q in goal[:, 3:]],
                        GRIP_OPEN_M * grip[:, None]]).astype(np.float32)
    n = t.num_frames
    cols = {
        "observation.state": pa.array(state.tolist(), type=pa.list_(pa.float32(), 14)),
        "action": pa.array(action.tolist(), type=pa.list_(pa.float32(), 7)),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / FPS),
        "frame_index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.full(n, episode, dtype=np.int64)),
        "index": pa.array(np.arange(start, start + n, dtype=np.int64)),
        "task_index": pa.array(np.zeros(n, dtype=np.int64)),
    }
    if png_wrist:
        pngs = [cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))[1].tobytes()
                for img in raw(t.seed)["wrist"]]
        image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        cols["observation.images.wrist"] = pa.array([{"bytes": b, "path": None} for b in pngs], type=image_type)
    return pa.table(cols)


def lerobot_info(version: str, episodes: int, frames: int, png_wrist: bool) -> dict:
    video = {"dtype": "video", "shape": [HT, W, 3], "names": ["height", "width", "channels"],
             "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"}}
    features = {
        "observation.state": {
            "dtype": "float32", "shape": [14],
            "names": ["x", "y", "z", "qx", "qy", "qz", "qw"] + [f"joint{i}" for i in range(1, 8)],
        },
        "action": {"dtype": "float32", "shape": [7], "names": ["x", "y", "z", "rx", "ry", "rz", "gripper"]},
        "observation.images.front": video,
        "observation.images.wrist": (
            {"dtype": "image", "shape": [HT, W, 3], "names": ["height", "width", "channel"]}
            if png_wrist else video
        ),
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    info = {"codebase_version": version, "robot_type": "panda", "total_episodes": episodes,
            "total_frames": frames, "total_tasks": 1, "chunks_size": 1000, "fps": FPS,
            "splits": {"train": f"0:{episodes}"}, "features": features}
    if version == "v2.1":
        info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
        info["video_path"] = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    else:
        info["data_path"] = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        info["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    return info


def write_lerobot(root: Path, trajs, version: str) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    png_wrist = version == "v2.1"  # v2.1 also exercises an embedded-image feature
    (root / "meta").mkdir(parents=True)
    total = sum(t.num_frames for t in trajs)
    (root / "meta" / "info.json").write_text(json.dumps(lerobot_info(version, len(trajs), total, png_wrist)))
    video_keys = ["observation.images.front"] + ([] if png_wrist else ["observation.images.wrist"])
    tables, episodes, start = [], [], 0
    for e, t in enumerate(trajs):
        table = lerobot_table(t, e, start, png_wrist=png_wrist)
        n = t.num_frames
        if version == "v2.1":
            path = root / f"data/chunk-000/episode_{e:06d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            for key in video_keys:
                cam = key.rsplit(".", 1)[1]
                write_mp4(root / f"videos/chunk-000/{key}/episode_{e:06d}.mp4", raw(t.seed)[cam])
            episodes.append({"episode_index": e, "tasks": ["lift the cube"], "length": n})
        else:
            tables.append(table)
            row = {"episode_index": e, "tasks": ["lift the cube"], "length": n, "data/chunk_index": 0,
                   "data/file_index": 0, "dataset_from_index": start, "dataset_to_index": start + n,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
            for key in video_keys:
                row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                            f"videos/{key}/from_timestamp": start / FPS,
                            f"videos/{key}/to_timestamp": (start + n) / FPS})
            episodes.append(row)
        start += n
    if version == "v2.1":
        (root / "meta" / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in episodes))
        task = {"task_index": 0, "task": "lift the cube"}
        (root / "meta" / "tasks.jsonl").write_text(json.dumps(task) + "\n")
        return
    path = root / "data/chunk-000/file-000.parquet"
    path.parent.mkdir(parents=True)
    pq.write_table(pa.concat_tables(tables), path)
    for key in video_keys:
        cam = key.rsplit(".", 1)[1]
        packed = [img for t in trajs for img in raw(t.seed)[cam]]
        write_mp4(root / f"videos/{key}/chunk-000/file-000.mp4", packed)
    meta = root / "meta/episodes/chunk-000/file-000.parquet"
    meta.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(episodes), meta)
    tasks = pa.table({"task_index": [0], "__index_level_0__": ["lift the cube"]})
    pq.write_table(tasks, root / "meta/tasks.parquet")


@pytest.fixture(scope="module", params=["v2.1", "v3.0"])
def lerobot_dataset(request, tmp_path_factory, demos):
    root = tmp_path_factory.mktemp(f"lerobot_{request.param}") / "panda_lift"
    write_lerobot(root, demos, request.param)
    return request.param, root


def test_lerobot_absolute_targets_give_the_recorded_rows(lerobot_dataset, demos):
    version, root = lerobot_dataset
    source = LeRobotSource(str(root), SPEC, arms=LEROBOT_ARMS, task="lift")
    imported = list(source.trajectories())
    assert len(imported) == 2
    for got, want in zip(imported, demos):
        # v2.1's wrist camera is an embedded PNG: lossless, so the JPEG bytes come back exactly.
        assert_matches(got, want, exact_frames={"wrist"} if version == "v2.1" else set())
        assert got.meta["codebase_version"] == version and got.meta["instruction"] == ["lift the cube"]
    assert len({t.source_id for t in imported}) == 2
    assert [t.layout for t in imported] == [0, 1]
    bundle = build_train_bundle(imported, SPEC, 3, 2)
    recorded = build_train_bundle(demos, SPEC, 3, 2)
    assert [b.start for b in bundle.blocks] == [b.start for b in recorded.blocks]
    np.testing.assert_allclose([b.rows for b in bundle.blocks], [b.rows for b in recorded.blocks], atol=2e-6)


def test_lerobot_without_targets_takes_the_next_observed_pose(lerobot_dataset, demos):
    _, root = lerobot_dataset
    arms = {"arm": {k: v for k, v in LEROBOT_ARMS["arm"].items() if not k.startswith("target_")}}
    (got,) = LeRobotSource(str(root), SPEC, arms=arms, episodes=[1]).trajectories()
    poses = ee(demos[1])
    expected = np.array([pose_delta(poses[f], poses[f + 1]) for f in range(N - 1)])
    np.testing.assert_allclose(got.actions[:, :6], expected, atol=1e-6)
    np.testing.assert_allclose(got.actions[:, 6], demos[1].actions[:, 6], atol=1e-6)
    assert got.task == "panda_lift" and got.meta["targets"] == {"arm": "next_observation"}


def test_lerobot_clear_errors(tmp_path, lerobot_dataset):
    _, root = lerobot_dataset
    with pytest.raises(DemoImportError, match=r"needs `arms` selectors for \['arm'\]"):
        LeRobotSource(str(root), SPEC)
    bad = {"arm": {**LEROBOT_ARMS["arm"], "joints": "observation.joints"}}
    with pytest.raises(DemoImportError, match="no feature 'observation.joints'.*observation.state"):
        next(LeRobotSource(str(root), SPEC, arms=bad).trajectories())
    with pytest.raises(DemoImportError, match="no feature 'observation.images.top' for camera 'front'"):
        next(LeRobotSource(str(root), SPEC, arms=LEROBOT_ARMS, cameras={"front": "observation.images.top"})
             .trajectories())
    with pytest.raises(DemoImportError, match="no episodes \\[7\\]"):
        next(LeRobotSource(str(root), SPEC, arms=LEROBOT_ARMS, episodes=[7]).trajectories())
    with pytest.raises(DemoImportError, match="not a LeRobot dataset folder"):
        next(LeRobotSource(str(tmp_path), SPEC, arms=LEROBOT_ARMS).trajectories())
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v1.6", "features": {}}))
    with pytest.raises(DemoImportError, match="v1.6.*not supported"):
        next(LeRobotSource(str(old), SPEC, arms=LEROBOT_ARMS).trajectories())
    assert isinstance(SOURCES["lerobot"](path=str(root), spec=SPEC, arms=LEROBOT_ARMS), LeRobotSource)


# --------------------------------------------------------------------------------------------------
# Conversions
# --------------------------------------------------------------------------------------------------


def test_orientation_formats_agree():
    rng = np.random.default_rng(3)
    for _ in range(5):
        roll, pitch, yaw = rng.uniform(-math.pi, math.pi, 3)

        cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
        rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        R = rz @ ry @ rx
        (q,) = orientation_to_quat(np.array([[roll, pitch, yaw]]), "euler_xyz")
        np.testing.assert_allclose(quat_to_mat(q), R, atol=1e-12)
        (q_rv,) = orientation_to_quat(rotvec_from_quat(q)[None], "rotvec")
        (q_xyzw,) = orientation_to_quat(xyzw(q)[None], "quat_xyzw")
        np.testing.assert_allclose(quat_to_mat(q_rv), R, atol=1e-12)
        np.testing.assert_allclose(q_xyzw, q, atol=1e-12)
    with pytest.raises(DemoImportError, match="needs 4 columns"):
        orientation_to_quat(np.zeros((2, 3)), "quat_wxyz")


def test_selectors():
    assert parse_selector("obs/robot0_eef_pos") == ("obs/robot0_eef_pos", None)
    assert parse_selector("action[6]") == ("action", 6)
    assert parse_selector("observation.state[7:14]") == ("observation.state", slice(7, 14))
    assert parse_selector("actions[-1]") == ("actions", -1)
    assert parse_selector("x[3:]") == ("x", slice(3, None))
    with pytest.raises(DemoImportError, match="empty index"):
        parse_selector("action[]")
