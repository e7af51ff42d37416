"""LeRobot v2.x / v3.0 datasets as demonstrations (``demos=lerobot``)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..demos import Trajectory
from ..types import CameraCalibration, EmbodimentSpec, FloatArray, ImageArray
from .fields import (
    LEROBOT_VERSIONS,
    ArmFields,
    DemoImportError,
    _arm_fields,
    _columns,
    _read_arm,
    build_trajectory,
    file_sha256,
    parse_selector,
)

# --------------------------------------------------------------------------------------------------
# LeRobot
# --------------------------------------------------------------------------------------------------


def _jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _arrow_column(table: Any, key: str) -> FloatArray:
    """A feature column as an ``(N, k)`` float array (list columns flattened without Python loops)."""
    import pyarrow as pa

    col = table.column(key).combine_chunks()
    n = len(col)
    kind = col.type
    if pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind) or pa.types.is_large_list(kind):
        flat = col.flatten().to_numpy(zero_copy_only=False)
        if n and flat.size % n:
            raise DemoImportError(f"feature {key!r} has rows of different lengths.")
        return np.asarray(flat, dtype=float).reshape(n, -1)
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=float).reshape(n, 1)


def read_video_frames(path: str | Path, start_s: float, count: int, fps: float) -> list[ImageArray]:
    """``count`` consecutive RGB frames from ``start_s`` seconds into an mp4 (ffmpeg, accurate seek)."""
    import imageio_ffmpeg

    path = Path(path)
    if not path.exists():
        raise DemoImportError(f"video {path} is missing; download the dataset's videos too.")
    # Seek half a frame early so rounding of the stored timestamp never skips the first frame.
    seek = max(0.0, float(start_s) - 0.5 / float(fps))
    params = ["-ss", f"{seek:.6f}"] if seek > 0 else []
    gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24", input_params=params,
                                     output_params=["-frames:v", str(int(count))])
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3) for buf in gen]
    if len(frames) != count:
        raise DemoImportError(
            f"{path}: {len(frames)} frames from {start_s:.3f} s, {count} expected; the video is "
            f"shorter than its episode metadata says."
        )
    return frames


def _decode_image(value: Any, key: str) -> ImageArray:
    import cv2

    data = value.get("bytes") if isinstance(value, Mapping) else value
    if not data:
        raise DemoImportError(
            f"image feature {key!r} stores a path, not bytes; only embedded images are read."
        )
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DemoImportError(f"image feature {key!r} holds bytes that do not decode as an image.")
    # cv2's stub types the result as any integer or float array; a decoded 8-bit image stays uint8.
    return cast(ImageArray, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _exported_arms(path: Path) -> dict[str, Any] | None:
    """The ``arms`` selectors RoboICL's LeRobot export writes into ``meta/info.json`` (else ``None``)."""
    try:
        info = json.loads((path / "meta" / "info.json").read_text())
    except (OSError, ValueError):
        return None
    arms = (info.get("roboicl") or {}).get("arms") if isinstance(info, dict) else None
    return dict(arms) if isinstance(arms, dict) else None


class LeRobotSource:
    """``DemoSource`` over a LeRobot dataset folder (``codebase_version`` v2.0/v2.1 or v3.0).

    v2.x keeps one parquet file and one mp4 per camera per episode and lists episodes in
    ``meta/episodes.jsonl``; v3.0 packs many episodes per file and gives each episode's rows
    (``dataset_from_index``/``dataset_to_index``, ``data/chunk_index``, ``data/file_index``) and
    video segment (``videos/<key>/{chunk_index, file_index, from_timestamp}``) in
    ``meta/episodes/chunk-*/file-*.parquet``. File names come from ``info.json``'s
    ``data_path``/``video_path`` templates.

    LeRobot has no EE-pose convention, so ``arms`` is required (a dataset RoboICL exported names them
    in ``info.json``, read when ``arms`` is not given): for each arm of the spec, the
    selectors of its EE position/orientation and joints, and optionally of absolute targets
    (``None``: the next observed pose) and of the gripper command with its open/closed values.
    Camera ``c`` reads feature ``observation.images.<c>`` unless ``cameras`` maps it. A frame's
    last action has no following observation and is dropped.
    """

    name = "lerobot"

    def __init__(
        self,
        path: str,
        spec: EmbodimentSpec,
        *,
        arms: Mapping[str, ArmFields | Mapping[str, Any]] | None = None,
        cameras: Mapping[str, str] | None = None,
        task: str | None = None,
        embodiment: str | None = None,
        episodes: Sequence[int] | None = None,
        count: int | None = None,
        flip_images: bool = False,
        initial_gripper: float = 1.0,
        calibration: Mapping[str, CameraCalibration] | None = None,
    ) -> None:
        self.path = Path(path).expanduser()
        self.spec = spec
        if arms is None:  # a dataset RoboICL exported names its own columns
            arms = _exported_arms(self.path)
        missing = [a for a in spec.arm_names if a not in (arms or {})]
        if missing:
            raise DemoImportError(
                f"LeRobotSource needs `arms` selectors for {missing}, e.g. arms={{'{missing[0]}': "
                f"{{'ee_position': 'observation.state[0:3]', 'ee_orientation': 'observation.state[3:7]', "
                f"'joints': 'observation.state[7:14]', 'gripper': 'action[6]'}}}}."
            )
        self.arm_fields = {a: _arm_fields(v, None, a) for a, v in dict(arms or {}).items()}
        unknown = sorted(set(self.arm_fields) - set(spec.arm_names))
        if unknown:
            raise DemoImportError(
                f"arms {unknown} are not arms of {spec.name!r} ({', '.join(spec.arm_names)})."
            )
        self.cameras = {c: (cameras or {}).get(c, f"observation.images.{c}") for c in spec.camera_names}
        self.task = task
        self.embodiment = embodiment
        self.episodes = list(episodes) if episodes is not None else None
        self.count = count
        self.flip_images = bool(flip_images)
        self.initial_gripper = float(initial_gripper)
        self.calibration = dict(calibration or {})
        self._hashes: dict[Path, str] = {}

    # ---- metadata ------------------------------------------------------------------------------

    def _info(self) -> dict[str, Any]:
        path = self.path / "meta" / "info.json"
        if not path.exists():
            raise DemoImportError(f"{self.path} has no meta/info.json; it is not a LeRobot dataset folder.")
        info: dict[str, Any] = json.loads(path.read_text())
        version = str(info.get("codebase_version", ""))
        if version not in LEROBOT_VERSIONS:
            raise DemoImportError(
                f"{path}: codebase_version {version!r} is not supported ({', '.join(LEROBOT_VERSIONS)}); "
                f"convert the dataset with LeRobot's converter first."
            )
        features = info.get("features", {})
        for cam, key in self.cameras.items():
            if key not in features:
                have = [k for k, v in features.items() if v.get("dtype") in ("video", "image")]
                raise DemoImportError(
                    f"{path} has no feature {key!r} for camera {cam!r} (its image features: "
                    f"{', '.join(have) or 'none'}); map it in `cameras`."
                )
        return info

    def _episode_rows(self, info: Mapping[str, Any]) -> list[dict[str, Any]]:
        meta = self.path / "meta"
        if str(info["codebase_version"]).startswith("v2"):
            path = meta / "episodes.jsonl"
            if not path.exists():
                raise DemoImportError(f"{path} is missing; a v2 dataset lists its episodes there.")
            rows = _jsonl(path)
        else:
            import pyarrow.parquet as pq

            files = sorted((meta / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise DemoImportError(
                    f"{meta / 'episodes'} holds no parquet files; a v3.0 dataset lists its episodes there."
                )
            rows = [r for p in files for r in pq.read_table(p).to_pylist()]
        by_index = {int(r["episode_index"]): r for r in rows}
        wanted = sorted(by_index) if self.episodes is None else [int(e) for e in self.episodes]
        missing = [e for e in wanted if e not in by_index]
        if missing:
            raise DemoImportError(f"{self.path} has no episodes {missing[:5]} (it has {len(by_index)}).")
        if self.count is not None:
            if len(wanted) < self.count:
                raise DemoImportError(
                    f"{self.path} holds {len(wanted)} episodes, {self.count} requested; lower the shots."
                )
            wanted = wanted[: self.count]
        return [by_index[e] for e in wanted]

    def _hash(self, path: Path) -> str:
        if path not in self._hashes:
            self._hashes[path] = file_sha256(path)
        return self._hashes[path]

    # ---- episodes ------------------------------------------------------------------------------

    def trajectories(self) -> Iterator[Trajectory]:
        info = self._info()
        for row in self._episode_rows(info):
            yield self._read(info, row)

    def _read(self, info: Mapping[str, Any], episode: Mapping[str, Any]) -> Trajectory:
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        v3 = str(info["codebase_version"]) == "v3.0"
        e = int(episode["episode_index"])
        chunk = e // int(info.get("chunks_size", 1000))
        if v3:
            data_path = self.path / info["data_path"].format(
                chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
            )
        else:
            data_path = self.path / info["data_path"].format(episode_chunk=chunk, episode_index=e)
        if not data_path.exists():
            raise DemoImportError(f"episode {e}: data file {data_path} is missing.")
        table = pq.read_table(data_path)
        if "episode_index" in table.column_names:
            # pyarrow-stubs accept only Scalars here; pyarrow itself wraps a Python int.
            table = table.filter(pc.equal(table["episode_index"], e))  # type: ignore[call-overload]
        if "frame_index" in table.column_names:
            table = table.sort_by("frame_index")
        n = table.num_rows
        where = f"{self.path} episode {e}"
        expected: int | None
        if v3:
            expected = int(episode["dataset_to_index"]) - int(episode["dataset_from_index"])
        else:
            expected = episode.get("length")
        if expected is not None and int(expected) != n:
            raise DemoImportError(
                f"{where}: {n} rows in {data_path.name}, the episode metadata says {expected}."
            )

        def read(selector: str) -> FloatArray:
            key, idx = parse_selector(selector)
            if key not in table.column_names:
                raise DemoImportError(
                    f"{where} has no feature {key!r} (its columns: {', '.join(table.column_names)}); "
                    f"fix the selector {selector!r}."
                )
            return _columns(_arrow_column(table, key), idx, selector)

        arms = {arm: _read_arm(fl, read, n, n - 1, where) for arm, fl in self.arm_fields.items()}

        fps = float(info.get("fps", self.spec.control_hz))
        frames = self._frames(info, episode, table, n, fps, v3, chunk, where)
        tasks = episode.get("tasks") or []
        digest = self._hash(data_path)
        targets = {a: ("absolute" if s.targets is not None else "next_observation") for a, s in arms.items()}
        return build_trajectory(
            self.spec, arms, frames,
            source_id=hashlib.sha256(f"{digest}/episode_{e}".encode()).hexdigest(),
            task=self.task or self.path.name,
            embodiment=self.embodiment,
            initial_gripper=self.initial_gripper,
            calibration=self.calibration,
            layout=e,
            meta={"importer": "lerobot", "path": str(self.path), "codebase_version": info["codebase_version"],
                  "episode_index": e, "data_file": str(data_path.relative_to(self.path)),
                  "data_sha256": digest, "fps": fps, "instruction": list(tasks), "targets": targets},
        )

    def _frames(self, info: Mapping[str, Any], episode: Mapping[str, Any], table: Any, n: int, fps: float,
                v3: bool, chunk: int, where: str) -> dict[str, list[ImageArray]]:
        """Each mapped camera's N frames, from the episode's video file or its image column."""
        e = int(episode["episode_index"])
        first_ts = float(table["timestamp"][0].as_py()) if "timestamp" in table.column_names and n else 0.0
        frames: dict[str, list[ImageArray]] = {}
        for cam, key in self.cameras.items():
            feature = info["features"][key]
            if feature.get("dtype") == "video":
                if v3:
                    video = self.path / info["video_path"].format(
                        video_key=key,
                        chunk_index=int(episode[f"videos/{key}/chunk_index"]),
                        file_index=int(episode[f"videos/{key}/file_index"]),
                    )
                    start = float(episode[f"videos/{key}/from_timestamp"]) + first_ts
                else:
                    video = self.path / info["video_path"].format(
                        episode_chunk=chunk, video_key=key, episode_index=e
                    )
                    start = first_ts
                images = read_video_frames(video, start, n, fps)
            elif feature.get("dtype") == "image":
                images = [_decode_image(v, key) for v in table.column(key).to_pylist()]
            else:
                raise DemoImportError(
                    f"{where}: feature {key!r} is {feature.get('dtype')!r}, not video or image."
                )
            frames[cam] = [img[::-1] if self.flip_images else img for img in images]

        return frames
