"""LeRobot v2.x / v3.0 datasets as demonstrations (``demos=lerobot``)."""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..demos import Trajectory
from ..types import CameraCalibration, EmbodimentSpec, FloatArray, ImageArray
from .fields import (
    LEROBOT_VERSIONS,
    MAX_ROWS,
    ArmFields,
    DemoImportError,
    _arm_fields,
    _columns,
    _read_arm,
    build_trajectory,
    check_finite,
    checked_path,
    file_sha256,
    first_line,
    json_kind,
    parse_json,
    parse_selector,
    read_text,
)

# --------------------------------------------------------------------------------------------------
# LeRobot
# --------------------------------------------------------------------------------------------------

#: What each refusal of a damaged dataset file tells the user to do.
_REDOWNLOAD = "re-download or re-export the dataset"
#: The same for a damaged ``meta/info.json``.
_INFO_FIX = f"restore meta/info.json: {_REDOWNLOAD}"
#: Most rows one parquet file may declare: a v3.0 data file packs many episodes, each at most
#: ``MAX_ROWS`` long; more is a damaged file, refused before it is decoded.
MAX_FILE_ROWS = 50_000_000


def _read_parquet(path: Path, what: str) -> Any:
    """A parquet file as a pyarrow table: checked, its declared row count bounded, damage named."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    checked_path(path, what, _REDOWNLOAD)
    try:
        rows = pq.ParquetFile(path).metadata.num_rows
        if rows > MAX_FILE_ROWS:
            raise DemoImportError(
                f"{path} declares {rows} rows, more than the {MAX_FILE_ROWS} a {what} may hold; it is damaged: "
                f"{_REDOWNLOAD}."
            )
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise DemoImportError(
            f"{path} is not a readable parquet file ({first_line(exc)}); it is truncated or damaged: "
            f"{_REDOWNLOAD}."
        ) from None


def _whole(value: Any, name: str, where: str) -> int:
    """A metadata value that must be a whole number (ints, and floats with no fraction)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise DemoImportError(f"{where}: {name!r} is {value!r}, not a whole number; {_REDOWNLOAD}.")
    if not math.isfinite(float(value)) or float(value) != int(value):
        raise DemoImportError(f"{where}: {name!r} is {value!r}, not a whole number; {_REDOWNLOAD}.")
    return int(value)


def _number(value: Any, name: str, where: str) -> float:
    """A metadata value that must be a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(value)):
        raise DemoImportError(f"{where}: {name!r} is {value!r}, not a finite number; {_REDOWNLOAD}.")
    return float(value)


def _arrow_column(table: Any, key: str, where: str) -> FloatArray:
    """A numeric feature column as an ``(N, k)`` float array (list columns flattened without Python
    loops); a null row, rows of different lengths or non-numbers are refused by name."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(key).combine_chunks()
    n = len(col)
    kind = col.type
    listed = pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind) or pa.types.is_large_list(kind)
    values = kind.value_type if listed else kind
    if not (pa.types.is_integer(values) or pa.types.is_floating(values) or pa.types.is_boolean(values)):
        raise DemoImportError(f"{where}: feature {key!r} is {kind}, not numeric; map a numeric feature.")
    if col.null_count:
        row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise DemoImportError(f"{where}: feature {key!r} row {row} is null; {_REDOWNLOAD}.")
    if not listed:
        return np.asarray(col.to_numpy(zero_copy_only=False), dtype=float).reshape(n, 1)
    if not pa.types.is_fixed_size_list(kind) and n:
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if lengths.min() != lengths.max():
            raise DemoImportError(
                f"{where}: feature {key!r} has rows of different lengths ({lengths.min()} to {lengths.max()} "
                f"numbers; row {int(np.flatnonzero(lengths != lengths[0])[0])} differs from row 0); {_REDOWNLOAD}."
            )
    flat = np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=float)
    return flat.reshape(n, flat.size // n if n else 0)


def read_video_frames(path: str | Path, start_s: float, count: int, fps: float) -> list[ImageArray]:
    """``count`` consecutive RGB frames from ``start_s`` seconds into an mp4 (ffmpeg, accurate seek)."""
    import imageio_ffmpeg

    path = Path(path)
    # stat first: ffmpeg would wait forever on a FIFO.
    checked_path(path, "video", "download the dataset's videos too")
    if not (math.isfinite(fps) and fps > 0 and math.isfinite(start_s)):
        raise DemoImportError(f"{path}: cannot seek to {start_s} s at {fps} frames per second; {_REDOWNLOAD}.")
    # Seek half a frame early so rounding of the stored timestamp never skips the first frame.
    seek = max(0.0, float(start_s) - 0.5 / float(fps))
    params = ["-ss", f"{seek:.6f}"] if seek > 0 else []
    try:
        gen = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24", input_params=params,
                                         output_params=["-frames:v", str(int(count))])
        meta = next(gen)
        w, h = meta["size"]
        frames = [np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3) for buf in gen]
    except (OSError, RuntimeError, StopIteration, KeyError, ValueError) as exc:
        reason = first_line(exc).replace(str(path), "the file")[:200]
        raise DemoImportError(f"video {path} cannot be decoded ({reason}); it is damaged or truncated: {_REDOWNLOAD}.") from None
    if len(frames) != count:
        raise DemoImportError(
            f"{path}: {len(frames)} frames from {start_s:.3f} s, {count} expected; the video is "
            f"shorter than its episode metadata says."
        )
    return frames


def _decode_image(value: Any, key: str, where: str) -> ImageArray:
    import cv2

    data = value.get("bytes") if isinstance(value, Mapping) else value
    if not data:
        raise DemoImportError(
            f"{where}: image feature {key!r} stores a path, not bytes; only embedded images are read."
        )
    if not isinstance(data, (bytes, bytearray)):
        raise DemoImportError(f"{where}: image feature {key!r} holds {type(data).__name__}, not image bytes.")
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DemoImportError(f"{where}: image feature {key!r} holds bytes that do not decode as an image.")
    # cv2's stub types the result as any integer or float array; a decoded 8-bit image stays uint8.
    return cast(ImageArray, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _load_info(path: Path) -> tuple[Path, dict[str, Any]]:
    """``meta/info.json`` of the dataset folder ``path`` (its path, its JSON object)."""
    checked_path(path, "LeRobot dataset folder", "check the source's `path` (demos.path=...)", folder=True)
    info_path = path / "meta" / "info.json"
    if not os.path.lexists(info_path):
        raise DemoImportError(
            f"{path} has no meta/info.json; it is not a LeRobot dataset folder: check the source's `path` "
            f"(demos.path=...)."
        )
    text = read_text(info_path, "LeRobot metadata file", _INFO_FIX)
    info: dict[str, Any] = parse_json(text, str(info_path), _INFO_FIX)
    return info_path, info


def _exported_arms(path: Path) -> dict[str, Any] | None:
    """The ``arms`` selectors RoboICL's LeRobot export writes into ``meta/info.json`` (else ``None``)."""
    _, info = _load_info(path)
    arms = (info.get("roboicl") or {}).get("arms") if isinstance(info.get("roboicl"), dict) else None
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

    Every file is checked with ``stat`` before it is opened (a FIFO, device or socket is refused,
    not read) and every metadata value before it is used; a damaged dataset ends in one
    ``DemoImportError`` naming the file.

    Options:
        path: the dataset folder (with meta/info.json)
        cameras: {camera: feature}; null: observation.images.<camera>
        arms: per arm column selectors; null: the column map a RoboICL export wrote
        episodes: the episode indices to read; null: all
        flip_images: true: flip frames upside down
        initial_gripper: the gripper target before the first recorded one
        calibration: per camera intrinsics/extrinsics; null: none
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
                f"LeRobotSource needs `arms` selectors for {missing}; give them as an override, e.g. "
                f"\"demos.arms={{{missing[0]}: {{ee_position: 'observation.state[0:3]', "
                f"ee_orientation: 'observation.state[3:7]', joints: 'observation.state[7:14]', "
                f"gripper: 'action[6]'}}}}\"."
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
        try:
            self.episodes = [int(e) for e in episodes] if episodes is not None else None
        except (TypeError, ValueError):
            raise DemoImportError(f"episodes={episodes!r} must be a list of episode indices.") from None
        self.count = count
        self.flip_images = bool(flip_images)
        self.initial_gripper = float(initial_gripper)
        self.calibration = dict(calibration or {})
        self._hashes: dict[Path, str] = {}

    # ---- metadata ------------------------------------------------------------------------------

    def _info(self) -> dict[str, Any]:
        """``info.json``, every value the import uses checked (a clean copy of those values)."""
        path, info = _load_info(self.path)
        fix = _INFO_FIX
        version = str(info.get("codebase_version", ""))
        if version not in LEROBOT_VERSIONS:
            raise DemoImportError(
                f"{path}: codebase_version {version!r} is not supported ({', '.join(LEROBOT_VERSIONS)}); "
                f"convert the dataset with LeRobot's converter first."
            )
        features = info.get("features", {})
        if not isinstance(features, dict):
            raise DemoImportError(f"{path}: 'features' is a JSON {json_kind(features)}, not a JSON object; {fix}.")
        for cam, key in self.cameras.items():
            if key not in features:
                have = [k for k, v in features.items() if isinstance(v, dict) and v.get("dtype") in ("video", "image")]
                raise DemoImportError(
                    f"{path} has no feature {key!r} for camera {cam!r} (its image features: "
                    f"{', '.join(have) or 'none'}); map it with demos.cameras={{{cam}: FEATURE}}."
                )
            if not isinstance(features[key], dict):
                raise DemoImportError(
                    f"{path}: feature {key!r} is a JSON {json_kind(features[key])}, not a JSON object; {fix}."
                )
        fps = info.get("fps", self.spec.control_hz)
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
            raise DemoImportError(f"{path}: 'fps' is {fps!r}; it must be the frame rate, a positive number; {fix}.")
        chunks = info.get("chunks_size", 1000)
        if isinstance(chunks, bool) or not isinstance(chunks, int) or chunks < 1:
            raise DemoImportError(f"{path}: 'chunks_size' is {chunks!r}; it must be a positive whole number; {fix}.")
        templates = ["data_path"]
        if any(features[k].get("dtype") == "video" for k in self.cameras.values()):
            templates.append("video_path")
        for name in templates:
            if not isinstance(info.get(name), str):
                got = "no" if name not in info else f"a JSON {json_kind(info[name])} as its"
                raise DemoImportError(f"{path} has {got} {name!r}, the template of its file names; {fix}.")
        return {**info, "fps": float(fps), "chunks_size": chunks, "features": features, "info_path": path}

    def _file(self, info: Mapping[str, Any], template: str, **fields: Any) -> Path:
        """``info[template]`` filled in with ``fields``: a path inside the dataset folder."""
        text = info[template]
        try:
            rel = Path(text.format(**fields))
        except (KeyError, IndexError, ValueError, AttributeError) as exc:
            raise DemoImportError(
                f"{info['info_path']}: {template} {text!r} cannot be filled in from {sorted(fields)} "
                f"({type(exc).__name__}: {exc}); {_INFO_FIX}."
            ) from None
        if rel.is_absolute() or ".." in rel.parts:
            raise DemoImportError(
                f"{info['info_path']}: {template} {text!r} gives {rel}, not a path inside the dataset folder; "
                f"{_INFO_FIX}."
            )
        return self.path / rel

    def _episode_rows(self, info: Mapping[str, Any]) -> list[dict[str, Any]]:
        meta = self.path / "meta"
        v3 = str(info["codebase_version"]) == "v3.0"
        found: list[tuple[str, Mapping[str, Any]]] = []  # (where, row)
        if not v3:
            path = meta / "episodes.jsonl"
            fix = f"a v2 dataset lists its episodes there: {_REDOWNLOAD}"
            for i, line in enumerate(read_text(path, "list of episodes", fix).splitlines(), 1):
                if line.strip():
                    found.append((f"{path} line {i}", parse_json(line, f"{path} line {i}", fix)))
        else:
            files = sorted((meta / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise DemoImportError(
                    f"{meta / 'episodes'} holds no parquet files; a v3.0 dataset lists its episodes there."
                )
            for p in files:
                found.extend((f"{p} row {i}", r) for i, r in enumerate(_read_parquet(p, "list of episodes").to_pylist()))
        by_index: dict[int, dict[str, Any]] = {}
        for where, row in found:
            if "episode_index" not in row:
                raise DemoImportError(f"{where} has no 'episode_index'; {_REDOWNLOAD}.")
            clean = self._episode(info, row, where, v3)
            by_index[clean["episode_index"]] = clean
        wanted = sorted(by_index) if self.episodes is None else self.episodes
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

    def _episode(self, info: Mapping[str, Any], row: Mapping[str, Any], where: str, v3: bool) -> dict[str, Any]:
        """One episode's metadata row with every value the import uses checked."""

        def need(key: str) -> Any:
            if key not in row:
                raise DemoImportError(f"{where} has no {key!r}; {_REDOWNLOAD}.")
            return row[key]

        clean: dict[str, Any] = {"episode_index": _whole(row["episode_index"], "episode_index", where),
                                 "where": where}
        if v3:
            for key in ("data/chunk_index", "data/file_index", "dataset_from_index", "dataset_to_index"):
                clean[key] = _whole(need(key), key, where)
            for key in self.cameras.values():
                if info["features"][key].get("dtype") == "video":
                    for part in ("chunk_index", "file_index"):
                        clean[f"videos/{key}/{part}"] = _whole(need(f"videos/{key}/{part}"), part, where)
                    name = f"videos/{key}/from_timestamp"
                    clean[name] = _number(need(name), name, where)
        elif row.get("length") is not None:
            clean["length"] = _whole(row["length"], "length", where)
        tasks = row.get("tasks") or []
        if isinstance(tasks, str):
            tasks = [tasks]
        clean["tasks"] = [str(t) for t in tasks] if isinstance(tasks, list) else []
        return clean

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
        import pyarrow as pa
        import pyarrow.compute as pc

        v3 = str(info["codebase_version"]) == "v3.0"
        e = int(episode["episode_index"])
        chunk = e // int(info["chunks_size"])
        if v3:
            data_path = self._file(info, "data_path", chunk_index=episode["data/chunk_index"],
                                   file_index=episode["data/file_index"])
        else:
            data_path = self._file(info, "data_path", episode_chunk=chunk, episode_index=e)
        table = _read_parquet(data_path, f"data file of episode {e}")
        where = f"{data_path} episode {e}"
        try:
            if "episode_index" in table.column_names:
                # pyarrow-stubs accept only Scalars here; pyarrow itself wraps a Python int.
                table = table.filter(pc.equal(table["episode_index"], e))  # type: ignore[call-overload]
            if "frame_index" in table.column_names:
                table = table.sort_by("frame_index")
        except pa.ArrowException as exc:
            raise DemoImportError(
                f"{where}: its episode_index / frame_index columns cannot be used ({first_line(exc)}); "
                f"{_REDOWNLOAD}."
            ) from None
        n = table.num_rows
        expected: int | None
        if v3:
            expected = int(episode["dataset_to_index"]) - int(episode["dataset_from_index"])
        else:
            expected = episode.get("length")
        if expected is not None and int(expected) != n:
            raise DemoImportError(
                f"{where}: {n} rows in {data_path.name}, the episode metadata ({episode['where']}) says {expected}."
            )
        if not 2 <= n <= MAX_ROWS:
            raise DemoImportError(
                f"{where} has {n} frames; a demonstration needs at least 2 (and at most {MAX_ROWS}): leave it "
                f"out with the source's `episodes`."
            )

        def read(selector: str) -> FloatArray:
            key, idx = parse_selector(selector)
            if key not in table.column_names:
                raise DemoImportError(
                    f"{where} has no feature {key!r} (its columns: {', '.join(table.column_names)}); "
                    f"fix the selector {selector!r}."
                )
            return _columns(_arrow_column(table, key, where), idx, selector, where)

        arms = {arm: _read_arm(fl, read, n, n - 1, where) for arm, fl in self.arm_fields.items()}

        fps = float(info["fps"])
        frames = self._frames(info, episode, table, n, fps, v3, chunk, where)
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
                  "data_sha256": digest, "fps": fps, "instruction": list(episode["tasks"]), "targets": targets},
            where=where,
        )

    def _frames(self, info: Mapping[str, Any], episode: Mapping[str, Any], table: Any, n: int, fps: float,
                v3: bool, chunk: int, where: str) -> dict[str, list[ImageArray]]:
        """Each mapped camera's N frames, from the episode's video file or its image column."""
        e = int(episode["episode_index"])
        first_ts = 0.0
        if "timestamp" in table.column_names:
            stamps = _arrow_column(table, "timestamp", where)[:1]
            check_finite(stamps, "timestamp", where)
            first_ts = float(stamps[0, 0])
        frames: dict[str, list[ImageArray]] = {}
        for cam, key in self.cameras.items():
            feature = info["features"][key]
            if feature.get("dtype") == "video":
                if v3:
                    video = self._file(info, "video_path", video_key=key,
                                       chunk_index=episode[f"videos/{key}/chunk_index"],
                                       file_index=episode[f"videos/{key}/file_index"])
                    start = float(episode[f"videos/{key}/from_timestamp"]) + first_ts
                else:
                    video = self._file(info, "video_path", episode_chunk=chunk, video_key=key, episode_index=e)
                    start = first_ts
                images = read_video_frames(video, start, n, fps)
            elif feature.get("dtype") == "image":
                images = [_decode_image(v, key, where) for v in table.column(key).to_pylist()]
            else:
                raise DemoImportError(
                    f"{where}: feature {key!r} is {feature.get('dtype')!r}, not video or image."
                )
            frames[cam] = [img[::-1] if self.flip_images else img for img in images]

        return frames
