"""Demonstrations out of the store, in the formats other tools read: robomimic HDF5 and LeRobot v3.0.

Both carry every frame's proprioception and images, our action rows (world-frame EE increments
and the gripper target) and each row's absolute EE target, so our own importers
(``demo_import``) read an export back to the same rows (within 1e-6) and frames (within JPEG or
video compression of the stored JPEGs).

* **robomimic** (``data/demo_N/{actions, obs/*, next_obs/*, rewards, dones}``, per-demo
  ``num_samples``, ``data`` attribute ``env_args`` with ``env_name``, ``type`` and ``env_kwargs``,
  ``mask/{train, valid}``; from an embodiment that records its simulator, robosuite's Franka, also
  per demo ``states`` and ``model_file`` and ``env_args`` as robosuite reads them: the registered
  environment name and exactly what ``robosuite.make`` takes, our provenance in the root attribute
  ``roboicl``): ``obs/robot{i}_eef_pos``, ``robot{i}_eef_quat`` ([x, y, z, w], as
  robosuite writes it), ``robot{i}_joint_pos`` and ``<camera>_image`` (uint8, stored upside down as
  robosuite's OpenGL convention does); ``actions`` hold our rows with the gripper in robosuite's
  convention (-1 open, +1 closed); ``action_dict/abs_pos`` and ``abs_rot_axis_angle`` (one arm; with
  two, ``action_dict/<arm>_abs_pos`` ...) the absolute targets, in the world frame.
* **LeRobot v3.0** (``meta/info.json`` with ``codebase_version: v3.0``, ``meta/tasks.parquet``,
  ``meta/episodes/chunk-000/file-000.parquet``, ``data/chunk-000/file-000.parquet``,
  ``videos/observation.images.<camera>/chunk-000/file-000.mp4``): ``observation.state`` holds per arm
  the EE position, orientation ([w, x, y, z]), joints and gripper state; ``action`` our rows;
  ``action.ee_target`` per arm the absolute target position, orientation ([w, x, y, z]) and gripper.
  A frame's action moves it to the next frame; the last frame holds still. ``info.json`` also
  names these columns per arm under ``roboicl.arms``, which ``LeRobotSource`` reads when it is given
  no ``arms``. The rest is as LeRobot's own writer leaves a dataset (lerobot 0.4.4,
  ``datasets/lerobot_dataset.py``, ``utils.py``, ``compute_stats.py``, ``video_utils.py``), with no
  lerobot import (it pulls torch and numpy 2): ``tasks.parquet`` indexed by the task string as pandas
  stores an index, ``meta/stats.json`` and per-episode ``stats/<feature>/<stat>`` columns (min, max,
  mean, std, count, q01-q99; images per channel in [0, 1]), the ``meta/episodes/{chunk,file}_index``
  columns its editing tools read, and AV1 videos with its keyframe interval and quality.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .demos import Trajectory
from .geometry import accumulate_pose, rotvec_from_quat
from .images import decode_jpeg
from .types import EmbodimentSpec, FloatArray, ImageArray

FORMATS = ("lerobot", "robomimic")
#: robomimic's ``EnvType`` values (``robomimic.envs.env_base``).
ROBOMIMIC_ENV_TYPES = {"robosuite": 1, "gym": 2, "ig_momart": 3}


class ExportError(ValueError):
    """An export that cannot be written as asked (empty store, existing output)."""


def _targets(traj: Trajectory, spec: EmbodimentSpec) -> dict[str, FloatArray]:
    """Per arm, the absolute target of every row: ``(N-1, 8)`` of position, quat wxyz, gripper."""
    rows = np.asarray(traj.actions, float)
    out = {}
    for i, arm in enumerate(spec.arms):
        sl = spec.arm_slice(i)
        poses = [accumulate_pose(traj.states[f].arms[arm.name].ee_pose, rows[f, sl][:6]) for f in range(len(rows))]
        out[arm.name] = np.column_stack([np.asarray(poses).reshape(-1, 7), rows[:, sl][:, 6]])
    return out


def _state(traj: Trajectory, arm: str, key: str) -> FloatArray:
    states = [s.arms[arm] for s in traj.states]
    if key == "ee_pose":
        return np.asarray([a.ee_pose for a in states], float)
    if key == "joints":
        return np.asarray([a.joints for a in states], float)
    return np.asarray([[a.gripper] for a in states], float)


def _frames(traj: Trajectory, camera: str) -> ImageArray:
    return np.stack([decode_jpeg(bytes(j)) for j in traj.frames[camera]])


#: Names our exports as ours: a file in a LeRobot folder, a root attribute of a robomimic file.
#: ``overwrite`` replaces only an output that carries it.
MARKER = ".roboicl-export"


def _is_ours(path: Path, fmt: str) -> bool:
    if path.is_symlink():
        return False
    if fmt == "lerobot":
        return path.is_dir() and (path / MARKER).is_file()
    if not path.is_file():
        return False
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get(MARKER) == "robomimic")
    except (OSError, ValueError):  # not HDF5, truncated
        return False


def check_target(out: str | Path, fmt: str, overwrite: bool) -> Path:
    """``out`` as a path, or an ``ExportError`` (one line) when it is not ours to write or replace."""
    if not str(out).strip():
        raise ExportError("export.out is empty; give a path, or null for exports/<embodiment>/<task>-<format>.")
    out = Path(out).expanduser()
    what = "a LeRobot dataset folder" if fmt == "lerobot" else "a robomimic HDF5 file"
    here = Path.cwd().resolve()
    resolved = out.resolve()
    if resolved == here or resolved in here.parents:
        raise ExportError(f"export.out={out} is the current folder or one above it; name a new path for "
                          f"{what} (e.g. export.out=exports/{fmt}).")
    for parent in out.parents:
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise ExportError(f"export.out={out} lies under {parent}, which is not a folder; choose "
                                  f"another export.out.")
            break
    if not (out.exists() or out.is_symlink()):
        return out
    if not overwrite:
        raise ExportError(f"{out} exists; choose another export.out or set export.overwrite=true.")
    if not _is_ours(out, fmt):
        kind = "a symbolic link" if out.is_symlink() else "a folder" if out.is_dir() else "a file"
        raise ExportError(f"{out} is {kind} that no RoboICL {fmt} export wrote (it has no {MARKER} mark), so "
                          f"export.overwrite=true leaves it alone; choose another export.out or remove it "
                          f"yourself.")
    return out


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _remove_stale(out: Path) -> None:
    """Drop what an export that was killed left beside ``out`` (its process is gone)."""
    for stale in out.parent.glob(f".{out.name}.*-*"):
        kind, _, pid = stale.name[len(out.name) + 2:].rpartition("-")
        if kind in ("partial", "old") and pid.isdigit() and not _alive(int(pid)):
            _remove(stale)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def _staged(out: str | Path, fmt: str, overwrite: bool) -> Iterator[Path]:
    """Write an export to a temporary sibling of ``out`` and rename it into place when it is whole.

    A killed export leaves no partial output at ``out`` (only a hidden sibling, removed by the next
    export to the same place); ``overwrite`` replaces only a previous export (see ``MARKER``).
    """
    out = check_target(out, fmt, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(out)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    _remove(tmp)
    try:
        if fmt == "lerobot":
            tmp.mkdir()
            (tmp / MARKER).write_text(json.dumps({"format": fmt}) + "\n")
        yield tmp
        if out.is_dir() and not out.is_symlink():  # a previous export of ours (checked above)
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, old)
            os.replace(tmp, out)
            _remove(old)
        else:
            os.replace(tmp, out)
    except BaseException:
        _remove(tmp)
        raise


# --------------------------------------------------------------------------------------------------
# robomimic
# --------------------------------------------------------------------------------------------------


def _robomimic_env_args(trajectories: Sequence[Trajectory], spec: EmbodimentSpec, env_name: str | None,
                        env_type: int, require_sim_states: bool) -> dict[str, Any]:
    """``env_args``: as recorded with the simulator's states (robosuite's registered name and
    exactly what ``robosuite.make`` takes), else the task's name and the cameras."""
    missing = [t for t in trajectories if t.sim_states is None or not t.sim_model or not t.sim_env]
    if missing and (require_sim_states or len(missing) < len(trajectories)):
        task = trajectories[0].task
        raise ExportError(
            f"{len(missing)} of {len(trajectories)} {spec.name}/{task} demonstrations were recorded without "
            f"simulator states, which robomimic replays; move the store's {task}.hdf5 aside and record them "
            f"again (python -m roboicl_core record embodiment={spec.name} task={task} episodes={len(trajectories)}).")
    if not missing:
        sim = dict(trajectories[0].sim_env or {})
        return {"env_name": env_name or sim["env_name"], "type": int(sim.get("type", env_type)),
                "env_kwargs": sim["env_kwargs"]}
    return {"env_name": env_name or trajectories[0].task, "type": int(env_type),
            "env_kwargs": {"camera_names": list(spec.camera_names), "camera_heights": [c.height for c in spec.cameras],
                           "camera_widths": [c.width for c in spec.cameras], "control_freq": spec.control_hz}}


def export_robomimic(trajectories: Sequence[Trajectory], spec: EmbodimentSpec, out: str | Path, *,
                     env_name: str | None = None, env_type: int = 1, overwrite: bool = False,
                     require_sim_states: bool = False) -> Path:
    """Write ``trajectories`` as one robomimic HDF5 file at ``out``; returns its path.

    ``require_sim_states``: refuse demonstrations recorded without their simulator's states (an
    embodiment that records them, from a store written before it did).
    """
    import h5py

    if not trajectories:
        raise ExportError("no demonstrations to export; record some first (python -m roboicl_core record ...).")
    names = [f"demo_{k}" for k in range(len(trajectories))]
    env_args = _robomimic_env_args(trajectories, spec, env_name, env_type, require_sim_states)
    with _staged(out, "robomimic", overwrite) as tmp, h5py.File(tmp, "w") as f:
        f.attrs[MARKER] = "robomimic"
        # Our provenance, where robomimic and robosuite read nothing: the file's own attributes.
        f.attrs["roboicl"] = json.dumps({
            "embodiment": spec.name, "task": trajectories[0].task, "action_space": "world_ee_delta",
            "arms": list(spec.arm_names), "gripper": "actions[7i+6]: -1 open, +1 closed",
            "images": "upside down (robosuite's opengl convention)"})
        data = f.create_group("data")
        total = 0
        for name, traj in zip(names, trajectories):
            traj.check(spec)
            g = data.create_group(name)
            n = traj.num_frames - 1  # transitions
            rows = np.asarray(traj.actions, float).copy()
            targets = _targets(traj, spec)
            for i, arm in enumerate(spec.arms):
                grip = spec.gripper_column(i)
                rows[:, grip] = 1.0 - 2.0 * rows[:, grip]  # ours 1 open / 0 closed -> -1 / +1
                pose = _state(traj, arm.name, "ee_pose")
                obs = {f"robot{i}_eef_pos": pose[:, :3], f"robot{i}_eef_quat": pose[:, [4, 5, 6, 3]],
                       f"robot{i}_joint_pos": _state(traj, arm.name, "joints")}
                for key, values in obs.items():
                    g.create_dataset(f"obs/{key}", data=values[:n])
                    g.create_dataset(f"next_obs/{key}", data=values[1:])
                prefix = "" if len(spec.arms) == 1 else f"{arm.name}_"
                g.create_dataset(f"action_dict/{prefix}abs_pos", data=targets[arm.name][:, :3])
                g.create_dataset(f"action_dict/{prefix}abs_rot_axis_angle",
                                 data=np.asarray([rotvec_from_quat(q) for q in targets[arm.name][:, 3:7]]))
            for cam in spec.camera_names:
                images = _frames(traj, cam)[:, ::-1]  # robosuite's OpenGL convention: upside down
                g.create_dataset(f"obs/{cam}_image", data=images[:n], compression="gzip")
                g.create_dataset(f"next_obs/{cam}_image", data=images[1:], compression="gzip")
            g.create_dataset("actions", data=rows)
            rewards = np.zeros(n)
            rewards[-1] = 1.0 if traj.success else 0.0
            g.create_dataset("rewards", data=rewards)
            g.create_dataset("dones", data=(np.arange(n) == n - 1).astype(np.int64))
            if traj.sim_states is not None and traj.sim_model:
                # robomimic's playback: reset_from_xml_string(model_file), then states[t] per step.
                g.create_dataset("states", data=np.asarray(traj.sim_states, float)[:n])
                g.attrs["model_file"] = traj.sim_model
            g.attrs.update(num_samples=n, layout=traj.layout, seed=traj.seed, success=bool(traj.success),
                           source_id=traj.source_id)
            total += n
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(env_args)
        valid = names[-1:] if len(names) > 1 else []
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array([n.encode() for n in names if n not in valid], dtype="S"))
        mask.create_dataset("valid", data=np.array([n.encode() for n in valid], dtype="S"))
    return Path(out).expanduser()


def robomimic_arms(spec: EmbodimentSpec) -> dict[str, dict[str, str]] | None:
    """``RobomimicSource(arms=...)`` for an export with several arms (one arm reads the defaults)."""
    if len(spec.arms) == 1:
        return None
    return {arm.name: {"target_position": f"action_dict/{arm.name}_abs_pos",
                       "target_orientation": f"action_dict/{arm.name}_abs_rot_axis_angle"}
            for arm in spec.arms}


# --------------------------------------------------------------------------------------------------
# LeRobot v3.0
# --------------------------------------------------------------------------------------------------


def lerobot_arms(spec: EmbodimentSpec) -> dict[str, dict[str, Any]]:
    """Per arm, the selectors of its columns in an exported LeRobot dataset (``info.json`` ``roboicl.arms``)."""
    arms, s, t = {}, 0, 0
    for i, arm in enumerate(spec.arms):
        dof = len(arm.joint_names)
        arms[arm.name] = {
            "ee_position": f"observation.state[{s}:{s + 3}]",
            "ee_orientation": f"observation.state[{s + 3}:{s + 7}]",
            "orientation_format": "quat_wxyz",
            "joints": f"observation.state[{s + 7}:{s + 7 + dof}]",
            "target_position": f"action.ee_target[{t}:{t + 3}]",
            "target_orientation": f"action.ee_target[{t + 3}:{t + 7}]",
            "target_orientation_format": "quat_wxyz",
            "gripper": f"action[{spec.gripper_column(i)}]",
            "gripper_open": 1.0,
            "gripper_closed": 0.0,
        }
        s += 7 + dof + 1
        t += 8
    return arms


def _state_names(spec: EmbodimentSpec) -> list[str]:
    names = []
    for arm in spec.arms:
        p = f"{arm.name}." if len(spec.arms) > 1 else ""
        names += [f"{p}{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        names += [f"{p}{j}" for j in arm.joint_names] + [f"{p}gripper"]
    return names


#: LeRobot's own video settings: ``encode_video_frames``'s defaults as ``LeRobotDataset.save_episode``
#: calls it (lerobot 0.4.4, ``datasets/video_utils.py``): AV1 through SVT-AV1 at preset 12, CRF 30,
#: 4:2:0 and a keyframe every ``VIDEO_GOP`` frames, so a random frame read decodes at most one frame
#: before it (the encoder's default interval left one keyframe per episode or fewer).
VIDEO_CODEC, VIDEO_PIX_FMT, VIDEO_GOP, VIDEO_CRF, VIDEO_PRESET = "libsvtav1", "yuv420p", 2, 30, 12


def _write_video(path: Path, frames: list[ImageArray], fps: float) -> None:
    import subprocess

    import imageio_ffmpeg

    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = frames[0].shape[:2]
    command = [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-y", "-loglevel", "error",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
               "-c:v", VIDEO_CODEC, "-g", str(VIDEO_GOP), "-crf", str(VIDEO_CRF), "-preset", str(VIDEO_PRESET),
               "-pix_fmt", VIDEO_PIX_FMT, "-f", "mp4", str(path)]
    # SVT-AV1 prints its configuration to stderr unless told otherwise (SVT_LOG=1: errors only).
    done = subprocess.run(command, input=np.ascontiguousarray(np.stack(frames), dtype=np.uint8).tobytes(),
                          capture_output=True, env={**os.environ, "SVT_LOG": "1"}, check=False)
    if done.returncode != 0:
        raise ExportError(f"ffmpeg could not encode {path} ({done.stderr.decode(errors='replace').strip()[-300:]}); "
                          f"reinstall imageio-ffmpeg (its ffmpeg needs the {VIDEO_CODEC} encoder).")


# --------------------------------------------------------------------------------------------------
# LeRobot's statistics (``datasets/compute_stats.py``), hand-written so that no torch is needed
# --------------------------------------------------------------------------------------------------

#: The quantiles LeRobot writes, as ``q01`` ... ``q99`` (``DEFAULT_QUANTILES``).
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_QUANTILE_BINS = 5000


def _quantile(hist: FloatArray, edges: FloatArray, target: float) -> float:
    """``RunningQuantileStats._compute_single_quantile``: interpolated within the histogram bin."""
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumsum):
        return float(edges[-1])
    before = cumsum[idx - 1]
    inside = cumsum[idx] - before
    if inside == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx]))


def feature_stats(batch: Any) -> dict[str, FloatArray]:
    """Per column of ``batch`` (samples x columns) what LeRobot's ``RunningQuantileStats`` gives.

    min, max, mean, std (from the mean of squares), count and the ``QUANTILES`` from a
    5000-bin histogram; integer and low-precision data are promoted to float32 first, as LeRobot
    does since its uint8 overflow fix (0.4.4 squared uint8 pixels in uint8).
    """
    batch = np.asarray(batch)
    batch = batch.reshape(-1, batch.shape[-1])
    batch = batch.astype(np.result_type(batch.dtype, np.float32), copy=False)
    count = len(batch)
    mean = np.mean(batch, axis=0)
    stats: dict[str, FloatArray] = {"min": np.min(batch, axis=0), "max": np.max(batch, axis=0), "mean": mean}
    if count < 2:  # LeRobot's _compute_basic_stats: no histogram, quantiles at the mean
        stats.update(std=np.std(batch, axis=0), count=np.array([count]))
        return {**stats, **{_qkey(q): mean.copy() for q in QUANTILES}}
    stats["std"] = np.sqrt(np.maximum(0, np.mean(batch ** 2, axis=0) - mean ** 2))
    stats["count"] = np.array([count])
    columns = []
    for i in range(batch.shape[1]):
        edges = np.linspace(stats["min"][i] - 1e-10, stats["max"][i] + 1e-10, _QUANTILE_BINS + 1)
        hist = np.histogram(batch[:, i], bins=edges)[0].astype(float)
        columns.append([_quantile(hist, edges, q * count) for q in QUANTILES])
    for k, q in enumerate(QUANTILES):
        stats[_qkey(q)] = np.array([c[k] for c in columns])
    return stats


def _qkey(q: float) -> str:
    return f"q{int(q * 100):02d}"


def _sample_indices(n: int) -> list[int]:
    """``compute_stats.sample_indices``: the frames of an episode LeRobot computes image stats on."""
    low = min(100, n)
    samples = max(low, min(int(n ** 0.75), 10_000))
    return [int(i) for i in np.round(np.linspace(0, n - 1, samples)).astype(int)]


def _downsampled(image: ImageArray) -> ImageArray:
    """``auto_downsample_height_width`` of one channel-first image (150 pixels across from 300 on)."""
    _, height, width = image.shape
    if max(width, height) < 300:
        return image
    factor = int(width / 150) if width > height else int(height / 150)
    return image[:, ::factor, ::factor]


def _image_samples(frames: ImageArray) -> ImageArray:
    """The sampled frames of one episode, channel first and downsampled as LeRobot loads them."""
    return np.stack([_downsampled(np.ascontiguousarray(frames[i].transpose(2, 0, 1)))
                     for i in _sample_indices(len(frames))])


def image_stats(samples: ImageArray) -> dict[str, FloatArray]:
    """LeRobot's per-channel image stats of channel-first ``samples``: in [0, 1], each ``(3, 1, 1)``;
    ``count`` is the number of images."""
    channels = samples.shape[1]
    stats = feature_stats(samples.transpose(0, 2, 3, 1).reshape(-1, channels))
    return {k: (np.array([len(samples)]) if k == "count" else (v / 255.0).reshape(channels, 1, 1))
            for k, v in stats.items()}


def _stats_json(stats: dict[str, dict[str, FloatArray]]) -> dict[str, dict[str, Any]]:
    return {key: {k: np.asarray(v).tolist() for k, v in s.items()} for key, s in stats.items()}


#: The data table's columns: (name, arrow type, LeRobot dtype); the vectors' shapes come from the spec.
_NUMBER_COLUMNS = (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                   ("index", "int64"), ("task_index", "int64"))
_VECTOR_COLUMNS = ("observation.state", "action", "action.ee_target")


def _lerobot_episode(traj: Trajectory, spec: EmbodimentSpec, e: int, first: int, fps: float) -> dict[str, Any]:
    """One demonstration's columns (numpy, one row per frame) and its frames per camera."""
    traj.check(spec)
    n = traj.num_frames
    targets = _targets(traj, spec)
    state = np.hstack([np.hstack([_state(traj, a.name, "ee_pose"), _state(traj, a.name, "joints"),
                                  _state(traj, a.name, "gripper")]) for a in spec.arms])
    rows = np.vstack([np.asarray(traj.actions, float), np.zeros((1, spec.action_dim))])
    hold = []
    for i, arm in enumerate(spec.arms):  # the last frame holds still at its pose and last command
        grip = spec.gripper_column(i)
        rows[-1, grip] = traj.actions[-1][grip]
        hold.append(np.r_[traj.states[-1].arms[arm.name].ee_pose, traj.actions[-1][grip]])
    target = np.vstack([np.hstack([targets[a.name] for a in spec.arms]), np.hstack(hold)])
    return {
        "observation.state": state.astype(np.float64), "action": rows, "action.ee_target": target,
        "timestamp": (np.arange(n) / fps).astype(np.float32), "frame_index": np.arange(n),
        "episode_index": np.full(n, e), "index": np.arange(first, first + n), "task_index": np.zeros(n, np.int64),
        "frames": {cam: _frames(traj, cam) for cam in spec.camera_names},
    }


def _episode_stats(ep: dict[str, Any], spec: EmbodimentSpec) -> dict[str, dict[str, FloatArray]]:
    """``compute_episode_stats`` of one episode: every numeric feature, and the images sampled."""
    stats = {key: feature_stats(ep[key]) for key in _VECTOR_COLUMNS}
    for key, _ in _NUMBER_COLUMNS:  # one number a frame: LeRobot keeps the (1,) shape
        stats[key] = feature_stats(np.asarray(ep[key]).reshape(-1, 1))
    for cam in spec.camera_names:
        stats[f"observation.images.{cam}"] = image_stats(_image_samples(ep["frames"][cam]))
    return stats


def _dataset_stats(episodes: list[dict[str, Any]], spec: EmbodimentSpec) -> dict[str, dict[str, FloatArray]]:
    """``meta/stats.json``: the same statistics over every frame (images: every episode's samples).

    min, max, mean, std and count equal LeRobot's aggregate of the episodes' stats; the quantiles
    are those of the whole dataset rather than an aggregate of per-episode quantiles.
    """
    stats = {key: feature_stats(np.concatenate([ep[key] for ep in episodes])) for key in _VECTOR_COLUMNS}
    for key, _ in _NUMBER_COLUMNS:
        stats[key] = feature_stats(np.concatenate([ep[key] for ep in episodes]).reshape(-1, 1))
    for cam in spec.camera_names:
        stats[f"observation.images.{cam}"] = image_stats(
            np.concatenate([_image_samples(ep["frames"][cam]) for ep in episodes]))
    return stats


def _episode_row(ep: dict[str, Any], e: int, task_text: str, start_s: float, fps: float,
                 spec: EmbodimentSpec) -> dict[str, Any]:
    """One row of ``meta/episodes``, with the columns LeRobot's writer gives it, in its order."""
    n = len(ep["index"])
    row: dict[str, Any] = {"episode_index": e, "tasks": [task_text], "length": n,
                           "data/chunk_index": 0, "data/file_index": 0,
                           "dataset_from_index": int(ep["index"][0]), "dataset_to_index": int(ep["index"][0]) + n}
    for cam in spec.camera_names:
        key = f"observation.images.{cam}"
        row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                    f"videos/{key}/from_timestamp": start_s, f"videos/{key}/to_timestamp": start_s + n / fps})
    for feature, stats in _stats_json(_episode_stats(ep, spec)).items():
        row.update({f"stats/{feature}/{k}": v for k, v in stats.items()})
    row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
    return row


def _lerobot_info(spec: EmbodimentSpec, trajectories: Sequence[Trajectory], frames: int, fps: float) -> dict[str, Any]:
    """``meta/info.json``: the v3.0 layout, the features and the column map our importer reads."""
    vector: Callable[[list[str]], dict[str, Any]] = lambda names: {"dtype": "float64", "shape": [len(names)], "names": names}  # noqa: E731
    row_names = list(spec.action_columns())
    target_names = [f"{a.name}.{k}" if len(spec.arms) > 1 else k for a in spec.arms
                    for k in ("x", "y", "z", "qw", "qx", "qy", "qz", "gripper")]
    features: dict[str, Any] = {
        "observation.state": vector(_state_names(spec)),
        "action": vector(row_names),
        "action.ee_target": vector(target_names),
    }
    for cam in spec.cameras:
        # What LeRobot's get_video_info reads off the first video: PyAV's names for codec and format.
        features[f"observation.images.{cam.name}"] = {
            "dtype": "video", "shape": [cam.height, cam.width, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": cam.height, "video.width": cam.width, "video.codec": "av1",
                     "video.pix_fmt": VIDEO_PIX_FMT, "video.is_depth_map": False, "video.fps": _fps_value(fps),
                     "video.channels": 3, "has_audio": False},
        }
    features.update({k: {"dtype": t, "shape": [1], "names": None} for k, t in _NUMBER_COLUMNS})
    return {
        "codebase_version": "v3.0",
        "robot_type": spec.name,
        "total_episodes": len(trajectories),
        "total_frames": frames,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": _fps_value(fps),
        "splits": {"train": f"0:{len(trajectories)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features,
        "roboicl": {"embodiment": spec.name, "task": trajectories[0].task, "action_space": "world_ee_delta",
                    "arms": lerobot_arms(spec)},
    }


def _fps_value(fps: float) -> int | float:
    """LeRobot's fps is an int (``info.json``, ``get_video_info``); a fractional rate stays as it is."""
    return int(fps) if float(fps).is_integer() else float(fps)


def _tasks_table(tasks: Sequence[str]) -> Any:
    """``meta/tasks.parquet`` as pandas writes LeRobot's ``DataFrame({"task_index": ...}, index=tasks)``.

    LeRobot reads a frame's task as the row's index label (``meta.tasks.iloc[i].name``), so the
    task strings are the pandas index (``__index_level_0__`` and the ``pandas`` schema metadata),
    not a column.
    """
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(list(tasks), pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def export_lerobot(trajectories: Sequence[Trajectory], spec: EmbodimentSpec, out: str | Path, *,
                   instruction: str = "", overwrite: bool = False) -> Path:
    """Write ``trajectories`` as a LeRobot v3.0 dataset folder at ``out``; returns it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not trajectories:
        raise ExportError("no demonstrations to export; record some first (python -m roboicl_core record ...).")
    fps = float(spec.control_hz)
    task_text = instruction or trajectories[0].task
    episodes, first = [], 0
    for e, traj in enumerate(trajectories):
        episodes.append(_lerobot_episode(traj, spec, e, first, fps))
        first += traj.num_frames
    rows, start_s = [], 0.0
    for e, ep in enumerate(episodes):
        rows.append(_episode_row(ep, e, task_text, start_s, fps, spec))
        start_s += len(ep["index"]) / fps
    with _staged(out, "lerobot", overwrite) as tmp:
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        (tmp / "data" / "chunk-000").mkdir(parents=True)
        float_list = pa.list_(pa.float64())
        table = pa.table({
            **{k: pa.array(np.concatenate([ep[k] for ep in episodes]).tolist(), float_list) for k in _VECTOR_COLUMNS},
            **{k: pa.array(np.concatenate([ep[k] for ep in episodes]), getattr(pa, t)()) for k, t in _NUMBER_COLUMNS},
        })
        pq.write_table(table, tmp / "data" / "chunk-000" / "file-000.parquet")
        pq.write_table(pa.Table.from_pylist(rows), tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        pq.write_table(_tasks_table([task_text]), tmp / "meta" / "tasks.parquet")
        (tmp / "meta" / "stats.json").write_text(json.dumps(_stats_json(_dataset_stats(episodes, spec)), indent=4))
        for cam in spec.camera_names:
            _write_video(tmp / "videos" / f"observation.images.{cam}" / "chunk-000" / "file-000.mp4",
                         [f for ep in episodes for f in ep["frames"][cam]], fps)
        info = _lerobot_info(spec, trajectories, first, fps)
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return Path(out).expanduser()


__all__ = ["FORMATS", "MARKER", "QUANTILES", "VIDEO_GOP", "ExportError", "check_target", "export_lerobot",
           "export_robomimic", "feature_stats", "image_stats", "lerobot_arms", "robomimic_arms"]
