"""Demonstrations recorded elsewhere: robomimic HDF5 files and LeRobot v2.1 / v3.0 datasets.

Both importers yield ``Trajectory`` objects in our action space. Row ``f`` of arm ``a`` is the
world-frame increment from the observed EE pose at ``f`` to that step's absolute target
(``geometry.pose_delta``, the exact inverse of the executor's ``accumulate_pose``) followed by the
absolute gripper target (1 open, 0 closed). The absolute target is read from the dataset when it
holds one (absolute controller actions); otherwise the next observed EE pose is the target, which
is what a delta action achieved. Recorded delta actions are never rescaled, because their scale
and frame depend on a controller configuration a dataset rarely records faithfully.

Which dataset columns hold the EE pose, joints, targets and gripper command is described per arm
by ``ArmFields`` selectors: ``"obs/robot0_eef_pos"`` (robomimic: an HDF5 path inside a demo) or
``"observation.state[0:3]"`` (LeRobot: a feature column, optionally sliced).

h5py, pyarrow and imageio-ffmpeg are imported only when a source is read.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .demos import Trajectory
from .geometry import pose_delta, quat_from_rotvec, quat_mul, quat_normalize, quat_to_mat
from .images import encode_jpeg
from .types import ArmCommand, ArmState, CameraCalibration, EmbodimentSpec, RobotState

log = logging.getLogger("roboicl")
#: (camera, frame size) pairs already warned about being resized (once per process).
_RESIZE_WARNED: set[tuple[str, tuple[int, ...]]] = set()

ORIENTATION_FORMATS = ("quat_wxyz", "quat_xyzw", "rotvec", "euler_xyz")
TARGET_MODES = ("auto", "absolute", "next_observation")
LEROBOT_VERSIONS = ("v2.0", "v2.1", "v3.0")


class DemoImportError(ValueError):
    """A dataset cannot be imported as configured (missing key, unknown layout, bad shape)."""


# --------------------------------------------------------------------------------------------------
# Field selectors and conversions
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmFields:
    """Where one arm's data lives in a dataset.

    Each field is a selector: a key (an HDF5 path for robomimic, a feature name for LeRobot),
    optionally followed by ``[i]`` or ``[a:b]`` to take columns. ``target_position`` ``None``
    means "the next observed EE pose is the target".
    """

    ee_position: str
    ee_orientation: str
    joints: str
    orientation_format: str = "quat_wxyz"
    target_position: str | None = None
    target_orientation: str | None = None
    target_orientation_format: str = "rotvec"
    base_position: str | None = None
    """Position of the frame the absolute targets are given in (``None``: the world frame)."""
    base_orientation: str | None = None
    base_orientation_format: str = "quat_wxyz"
    gripper: str | None = None
    """The gripper command column (``None``: the gripper holds ``initial_gripper``)."""
    gripper_open: float = 1.0
    """The dataset's value for a fully open gripper command."""
    gripper_closed: float = 0.0

    def __post_init__(self) -> None:
        for name in ("orientation_format", "target_orientation_format", "base_orientation_format"):
            if getattr(self, name) not in ORIENTATION_FORMATS:
                raise DemoImportError(
                    f"{name}={getattr(self, name)!r} is not known; use one of "
                    f"{', '.join(ORIENTATION_FORMATS)}."
                )
        if (self.target_position is None) != (self.target_orientation is None):
            raise DemoImportError(
                "set both target_position and target_orientation (absolute targets) or neither "
                "(the next observed EE pose is the target)."
            )
        if (self.base_position is None) != (self.base_orientation is None):
            raise DemoImportError(
                "set both base_position and base_orientation, or neither (world-frame targets)."
            )
        if self.gripper_open == self.gripper_closed:
            raise DemoImportError(
                f"gripper_open and gripper_closed are both {self.gripper_open}; they must differ."
            )


def _arm_fields(value: ArmFields | Mapping[str, Any], default: ArmFields | None, arm: str) -> ArmFields:
    if isinstance(value, ArmFields):
        return value
    names = {f.name for f in fields(ArmFields)}
    unknown = sorted(set(value) - names)
    if unknown:
        raise DemoImportError(f"arm {arm!r}: unknown field(s) {unknown}; ArmFields has {sorted(names)}.")
    if default is not None:
        return replace(default, **dict(value))
    try:
        return ArmFields(**dict(value))
    except TypeError:
        raise DemoImportError(
            f"arm {arm!r} needs at least ee_position, ee_orientation and joints selectors, got {dict(value)}."
        ) from None


_SELECTOR = re.compile(r"^(?P<key>.+?)(?:\[(?P<a>-?\d*)(?P<colon>:)?(?P<b>-?\d*)\])?$")


def parse_selector(text: str) -> tuple[str, slice | int | None]:
    """``"action[0:3]"`` -> ``("action", slice(0, 3))``; ``"action[6]"`` -> ``("action", 6)``."""
    m = _SELECTOR.match(text.strip())
    if m is None or not m.group("key"):
        raise DemoImportError(f"selector {text!r} is not 'key', 'key[i]' or 'key[a:b]'.")
    a, b = m.group("a"), m.group("b")
    if m.group("colon"):
        return m.group("key"), slice(int(a) if a else None, int(b) if b else None)
    if a:
        return m.group("key"), int(a)
    if text.strip().endswith("]"):
        raise DemoImportError(f"selector {text!r} has an empty index.")
    return m.group("key"), None


def _columns(values: np.ndarray, index: slice | int | None, selector: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    arr = arr.reshape(len(arr), -1)
    if index is None:
        return arr
    try:
        out = arr[:, index]
    except IndexError:
        raise DemoImportError(f"selector {selector!r}: the data has only {arr.shape[1]} columns.") from None
    out = out.reshape(len(arr), -1)
    if out.shape[1] == 0:
        raise DemoImportError(f"selector {selector!r} selects no columns of {arr.shape[1]}.")
    return out


def _euler_xyz_quat(angles: np.ndarray) -> np.ndarray:
    """Extrinsic roll-pitch-yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``) as ``[w, x, y, z]``."""
    r, p, y = (float(v) for v in angles)
    qx = np.array([math.cos(r / 2), math.sin(r / 2), 0.0, 0.0])
    qy = np.array([math.cos(p / 2), 0.0, math.sin(p / 2), 0.0])
    qz = np.array([math.cos(y / 2), 0.0, 0.0, math.sin(y / 2)])
    return quat_mul(qz, quat_mul(qy, qx))


def orientation_to_quat(values: np.ndarray, fmt: str) -> np.ndarray:
    """``(N, k)`` orientations in ``fmt`` as unit quaternions ``(N, 4)`` ``[w, x, y, z]``."""
    arr = np.asarray(values, dtype=float).reshape(len(values), -1)
    width = {"quat_wxyz": 4, "quat_xyzw": 4, "rotvec": 3, "euler_xyz": 3}[fmt]
    if arr.shape[1] != width:
        raise DemoImportError(
            f"orientation format {fmt!r} needs {width} columns, the data has {arr.shape[1]}."
        )
    if fmt == "quat_wxyz":
        quats = arr
    elif fmt == "quat_xyzw":
        quats = arr[:, [3, 0, 1, 2]]
    elif fmt == "rotvec":
        quats = np.array([quat_from_rotvec(r) for r in arr]).reshape(-1, 4)
    else:
        quats = np.array([_euler_xyz_quat(r) for r in arr]).reshape(-1, 4)
    try:
        return np.array([quat_normalize(q) for q in quats]).reshape(-1, 4)
    except ValueError as exc:
        raise DemoImportError(f"an orientation in {fmt!r} is zero or not finite: {exc}") from None


def _to_world(poses: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Poses given in a base frame (``base`` = the base's world pose per row) in the world frame."""
    out = np.empty_like(poses)
    for i, (p, b) in enumerate(zip(poses, base)):
        out[i, :3] = b[:3] + quat_to_mat(b[3:]) @ p[:3]
        out[i, 3:] = quat_normalize(quat_mul(b[3:], p[3:]))
    return out


def gripper_targets(values: np.ndarray, open_value: float, closed_value: float) -> np.ndarray:
    """Dataset gripper commands as normalised openings: 1 at ``open_value``, 0 at ``closed_value``."""
    v = np.asarray(values, dtype=float).reshape(-1)
    return np.clip((v - closed_value) / (open_value - closed_value), 0.0, 1.0)


def file_sha256(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def _fit_frame(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """The frame at the spec's camera size (datasets are often rendered larger than we request)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DemoImportError(f"camera frames must be HxWx3 RGB, got shape {rgb.shape}.")
    if rgb.shape[:2] == (height, width):
        return rgb
    import cv2

    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


# --------------------------------------------------------------------------------------------------
# Arrays -> Trajectory
# --------------------------------------------------------------------------------------------------


@dataclass
class ArmSeries:
    """One arm's arrays as read from a dataset: N observations and at least N-1 command rows."""

    ee_pose: np.ndarray
    """``(N, 7)`` observed EE poses, world frame, ``[x, y, z, qw, qx, qy, qz]``."""
    joints: np.ndarray
    targets: np.ndarray | None
    """``(>= N-1, 7)`` absolute world-frame targets, or ``None`` (the next observed pose)."""
    grippers: np.ndarray | None
    """``(>= N-1,)`` normalised gripper targets, or ``None`` (held at the initial value)."""


def build_trajectory(
    spec: EmbodimentSpec,
    arms: Mapping[str, ArmSeries],
    frames: Mapping[str, Sequence[np.ndarray]],
    *,
    source_id: str,
    task: str,
    embodiment: str | None = None,
    initial_gripper: float = 1.0,
    calibration: Mapping[str, CameraCalibration] | None = None,
    layout: int = 0,
    seed: int = 0,
    success: bool = True,
    meta: dict[str, Any] | None = None,
) -> Trajectory:
    """Observed poses and absolute targets as a ``Trajectory`` of world-frame increments.

    ``frames[camera]`` holds N RGB arrays per camera of ``spec``; they are resized to the spec's
    camera size when they differ, then JPEG-encoded like every recorded frame.
    """
    where = f"demonstration {source_id[:16]}…"
    n = None
    for arm in spec.arms:
        if arm.name not in arms:
            raise DemoImportError(f"{where}: no data for arm {arm.name!r}; map it in `arms`.")
        series = arms[arm.name]
        if n is None:
            n = len(series.ee_pose)
        if len(series.ee_pose) != n or len(series.joints) != n:
            raise DemoImportError(
                f"{where}: arm {arm.name!r} has {len(series.ee_pose)} poses and {len(series.joints)} "
                f"joint rows for {n} observations."
            )
        if series.joints.shape[1] != arm.dof:
            raise DemoImportError(
                f"{where}: arm {arm.name!r} has {series.joints.shape[1]} joint columns but "
                f"{spec.name!r} names {arm.dof} joints ({', '.join(arm.joint_names)}); fix its "
                f"`joints` selector."
            )
        for what, arr in (("targets", series.targets), ("gripper commands", series.grippers)):
            if arr is not None and len(arr) < n - 1:
                raise DemoImportError(f"{where}: arm {arm.name!r} has {len(arr)} {what} for {n - 1} steps.")
    assert n is not None
    if n < 2:
        raise DemoImportError(f"{where} has {n} observation(s); a demonstration needs at least 2.")

    rows = np.zeros((n - 1, spec.action_dim))
    targets: list[dict[str, ArmCommand]] = [{} for _ in range(n - 1)]
    grip: dict[str, np.ndarray] = {}
    for a, arm in enumerate(spec.arms):
        series = arms[arm.name]
        poses = np.asarray(series.ee_pose, dtype=float)
        goal = poses[1:] if series.targets is None else np.asarray(series.targets, dtype=float)[: n - 1]
        g = (
            np.full(n - 1, float(initial_gripper))
            if series.grippers is None
            else np.asarray(series.grippers, dtype=float).reshape(-1)[: n - 1]
        )
        grip[arm.name] = g
        col = spec.arm_slice(a).start
        for f in range(n - 1):
            rows[f, col : col + 6] = pose_delta(poses[f], goal[f])
            rows[f, col + 6] = g[f]
            targets[f][arm.name] = ArmCommand(np.r_[goal[f, :3], quat_normalize(goal[f, 3:])], float(g[f]))

    states = []
    for f in range(n):
        states.append(
            RobotState(
                {
                    arm.name: ArmState(
                        joints=np.asarray(arms[arm.name].joints[f], dtype=float),
                        # The state's gripper is the previous command, as live embodiments report it.
                        gripper=float(initial_gripper if f == 0 else grip[arm.name][f - 1]),
                        ee_pose=np.asarray(arms[arm.name].ee_pose[f], dtype=float),
                    )
                    for arm in spec.arms
                }
            )
        )

    jpegs: dict[str, list[bytes]] = {}
    for cam in spec.cameras:
        seq = frames.get(cam.name)
        if seq is None or len(seq) != n:
            raise DemoImportError(
                f"{where}: camera {cam.name!r} has {0 if seq is None else len(seq)} frames for {n} "
                f"observations; map it in `cameras`."
            )
        shape = tuple(np.shape(seq[0])[:2]) if n else (cam.height, cam.width)
        if shape != (cam.height, cam.width) and (cam.name, shape) not in _RESIZE_WARNED:
            _RESIZE_WARNED.add((cam.name, shape))
            log.warning("%s: camera %r frames are %dx%d; resized to the embodiment's %dx%d", where, cam.name,
                        shape[1], shape[0], cam.width, cam.height)
        jpegs[cam.name] = [encode_jpeg(_fit_frame(img, cam.width, cam.height)) for img in seq]

    traj = Trajectory(
        source_id=source_id,
        task=task,
        embodiment=embodiment or spec.name,
        states=states,
        actions=rows,
        targets=targets,
        frames=jpegs,
        calibration=dict(calibration or {}),
        layout=int(layout),
        seed=int(seed),
        success=bool(success),
        meta=dict(meta or {}),
    )
    traj.check(spec)
    return traj


def _read_arm(fields_: ArmFields, read: Callable[[str], np.ndarray], n: int, rows: int,
              where: str) -> ArmSeries:
    """One arm's series through ``read(selector) -> (len, k) array`` (observations: ``n`` long)."""

    def pose(position: str, orientation: str, fmt: str, length: int) -> np.ndarray:
        pos = read(position)[:length]
        if pos.shape[1] != 3:
            raise DemoImportError(f"{where}: {position!r} has {pos.shape[1]} columns, a position needs 3.")
        return np.hstack([pos, orientation_to_quat(read(orientation)[:length], fmt)])

    ee = pose(fields_.ee_position, fields_.ee_orientation, fields_.orientation_format, n)
    joints = read(fields_.joints)[:n]
    targets = None
    if fields_.target_position is not None:
        assert fields_.target_orientation is not None
        targets = pose(fields_.target_position, fields_.target_orientation,
                       fields_.target_orientation_format, rows)
        if fields_.base_position is not None:
            assert fields_.base_orientation is not None
            base = pose(fields_.base_position, fields_.base_orientation, fields_.base_orientation_format, rows)
            targets = _to_world(targets, base)
    grippers = None
    if fields_.gripper is not None:
        raw = read(fields_.gripper)
        if raw.shape[1] != 1:
            raise DemoImportError(f"{where}: gripper selector {fields_.gripper!r} must select one column.")
        grippers = gripper_targets(raw[:rows], fields_.gripper_open, fields_.gripper_closed)
    return ArmSeries(ee, joints, targets, grippers)


# --------------------------------------------------------------------------------------------------
# robomimic
# --------------------------------------------------------------------------------------------------


def _controller_settings(env_args: Mapping[str, Any]) -> dict[str, Any]:
    """``absolute`` and ``frame`` of the recorded arm controller, from robosuite 1.4 or 1.5 configs."""
    cfg = (env_args.get("env_kwargs") or {}).get("controller_configs") or {}
    found: dict[str, Any] = {}

    def walk(node: Any) -> None:
        if isinstance(node, Mapping):
            if "control_delta" in node and "absolute" not in found:
                found["absolute"] = not bool(node["control_delta"])
            if "input_type" in node and "absolute" not in found:
                found["absolute"] = str(node["input_type"]) == "absolute"
            if "input_ref_frame" in node and "frame" not in found:
                found["frame"] = str(node["input_ref_frame"])
            for value in node.values():
                walk(value)

    walk(cfg)
    return found


class RobomimicSource:
    """``DemoSource`` over a robomimic HDF5 file (``data/demo_N/{actions, obs/<key>, next_obs/<key>}``).

    Defaults follow robosuite: arm ``i`` of the spec reads ``obs/robot{i}_eef_pos``,
    ``obs/robot{i}_eef_quat`` (stored ``[x, y, z, w]``), ``obs/robot{i}_joint_pos`` and the gripper
    command ``actions[7i+6]`` (-1 open, +1 closed); camera ``c`` reads ``obs/<c>_image``. Override
    any of these per arm with ``arms={"arm": {"joints": "obs/..."}}`` and per camera with
    ``cameras={"agentview": "obs/agentview_image"}``.

    ``targets``: ``absolute`` reads absolute EE targets (``action_dict/abs_pos`` +
    ``abs_rot_axis_angle`` as robomimic's action-dict conversion writes them, else the ``actions``
    of an absolute controller: position + axis-angle per arm); ``next_observation`` takes the next
    observed EE pose; ``auto`` uses absolute targets when the file has them. ``absolute_frame``
    (``auto`` = the controller's ``input_ref_frame``, else world) says whether they are in the
    world or the robot base frame (``obs/robot{i}_base_pos/_quat``). ``flip_images`` turns frames
    upright: robosuite's default ``opengl`` image convention stores them upside down. robosuite's
    ``robot{i}_gripper_qpos`` is not read: our state's gripper is the previous command.
    """

    name = "robomimic"

    def __init__(
        self,
        path: str,
        spec: EmbodimentSpec,
        *,
        task: str | None = None,
        embodiment: str | None = None,
        arms: Mapping[str, ArmFields | Mapping[str, Any]] | None = None,
        cameras: Mapping[str, str] | None = None,
        targets: str = "auto",
        absolute_frame: str = "auto",
        flip_images: bool = True,
        filter_key: str | None = None,
        demos: Sequence[str] | None = None,
        count: int | None = None,
        initial_gripper: float = 1.0,
        calibration: Mapping[str, CameraCalibration] | None = None,
    ) -> None:
        if targets not in TARGET_MODES:
            raise DemoImportError(f"targets={targets!r} is not known; use one of {', '.join(TARGET_MODES)}.")
        if absolute_frame not in ("auto", "world", "base"):
            raise DemoImportError(f"absolute_frame={absolute_frame!r} is not known; use auto, world or base.")
        self.path = Path(path).expanduser()
        self.spec = spec
        self.task = task
        self.embodiment = embodiment
        self.arm_overrides = dict(arms or {})
        unknown = sorted(set(self.arm_overrides) - set(spec.arm_names))
        if unknown:
            raise DemoImportError(
                f"arms {unknown} are not arms of {spec.name!r} ({', '.join(spec.arm_names)})."
            )
        self.cameras = {c: (cameras or {}).get(c, f"obs/{c}_image") for c in spec.camera_names}
        self.target_mode = targets
        self.absolute_frame = absolute_frame
        self.flip_images = bool(flip_images)
        self.filter_key = filter_key
        self.demos = list(demos) if demos is not None else None
        self.count = count
        self.initial_gripper = float(initial_gripper)
        self.calibration = dict(calibration or {})

    def _defaults(self, index: int, demo: Any, env_args: Mapping[str, Any], single: bool) -> ArmFields:
        p = f"robot{index}_"
        base = ArmFields(
            ee_position=f"obs/{p}eef_pos",
            ee_orientation=f"obs/{p}eef_quat",
            orientation_format="quat_xyzw",
            joints=f"obs/{p}joint_pos",
            gripper=f"actions[{7 * index + 6}]",
            gripper_open=-1.0,
            gripper_closed=1.0,
        )
        if self.target_mode == "next_observation":
            return base
        controller = _controller_settings(env_args)
        if single and "action_dict/abs_pos" in demo and "action_dict/abs_rot_axis_angle" in demo:
            base = replace(base, target_position="action_dict/abs_pos",
                           target_orientation="action_dict/abs_rot_axis_angle")
        elif controller.get("absolute"):
            base = replace(base, target_position=f"actions[{7 * index}:{7 * index + 3}]",
                           target_orientation=f"actions[{7 * index + 3}:{7 * index + 6}]")
        frame = self.absolute_frame if self.absolute_frame != "auto" else controller.get("frame", "world")
        if base.target_position is not None and frame == "base":
            base = replace(base, base_position=f"obs/{p}base_pos", base_orientation=f"obs/{p}base_quat",
                           base_orientation_format="quat_xyzw")
        return base

    def _demo_names(self, f: Any) -> list[str]:
        if "data" not in f:
            raise DemoImportError(f"{self.path} has no /data group; it is not a robomimic dataset.")
        if self.demos is not None:
            names = list(self.demos)
        elif self.filter_key is not None:
            if "mask" not in f or self.filter_key not in f["mask"]:
                have = sorted(f["mask"].keys()) if "mask" in f else []
                raise DemoImportError(f"{self.path} has no filter key {self.filter_key!r} (it has {have}).")
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["mask"][self.filter_key][()]]
        else:
            names = sorted(f["data"].keys(), key=lambda n: (len(n), n))
        missing = [n for n in names if n not in f["data"]]
        if missing:
            raise DemoImportError(f"{self.path} has no demonstrations {missing[:5]}.")
        if self.count is not None:
            if len(names) < self.count:
                raise DemoImportError(
                    f"{self.path} holds {len(names)} demonstrations, {self.count} requested; lower the shots."
                )
            names = names[: self.count]
        return names

    def trajectories(self) -> Iterator[Trajectory]:
        import h5py

        if not self.path.exists():
            raise DemoImportError(f"no robomimic file at {self.path}; check the source's `path`.")
        digest = file_sha256(self.path)
        with h5py.File(self.path, "r") as f:
            names = self._demo_names(f)
            env_args = json.loads(f["data"].attrs.get("env_args", "{}") or "{}")
            for index, name in enumerate(names):
                yield self._read(f["data"][name], name, index, env_args, digest)

    def _read(self, g: Any, name: str, index: int, env_args: Mapping[str, Any], digest: str) -> Trajectory:
        where = f"{self.path}:/data/{name}"
        single = len(self.spec.arms) == 1
        arm_fields = {
            arm.name: _arm_fields(self.arm_overrides.get(arm.name, {}),
                                  self._defaults(i, g, env_args, single), arm.name)
            for i, arm in enumerate(self.spec.arms)
        }
        if self.target_mode == "absolute" and any(fl.target_position is None for fl in arm_fields.values()):
            raise DemoImportError(
                f"{where} holds no absolute EE targets (no action_dict/abs_pos and a delta controller); "
                f"import it with targets='next_observation' or name the target columns in `arms`."
            )
        obs_keys = {
            s for fl in arm_fields.values()
            for s in (fl.ee_position, fl.ee_orientation, fl.joints, fl.base_position, fl.base_orientation)
            if s is not None
        } | set(self.cameras.values())
        obs_keys = {parse_selector(s)[0] for s in obs_keys}

        def dataset(key: str) -> Any:
            if key not in g:
                have = sorted(g["obs"].keys()) if "obs" in g else []
                raise DemoImportError(
                    f"{where} has no {key!r} (its obs keys: {', '.join(have) or 'none'}); map the right key "
                    f"in the source's `arms` / `cameras`."
                )
            return g[key]

        samples = len(dataset("actions"))
        # next_obs holds the observation after the last action: with it, every action row is kept.
        with_next = all(
            not k.startswith("obs/") or ("next_" + k) in g for k in obs_keys
        ) and "next_obs" in g
        n = samples + 1 if with_next else samples
        rows = n - 1

        def read(selector: str) -> np.ndarray:
            key, idx = parse_selector(selector)
            values = np.asarray(dataset(key)[()])
            if with_next and key.startswith("obs/"):
                values = np.concatenate([values, np.asarray(g["next_" + key][-1:])])
            return _columns(values, idx, selector)

        arms = {arm: _read_arm(fl, read, n, rows, where) for arm, fl in arm_fields.items()}
        frames: dict[str, list[np.ndarray]] = {}
        for cam, key in self.cameras.items():
            images = np.asarray(dataset(key)[()])
            if with_next:
                images = np.concatenate([images, np.asarray(g["next_" + key][-1:])])
            if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
                raise DemoImportError(
                    f"{where}:{key} is {images.dtype} {images.shape}, not (N, H, W, 3) uint8."
                )
            frames[cam] = [img[::-1] if self.flip_images else img for img in images[:n]]
        targets = {a: ("absolute" if s.targets is not None else "next_observation") for a, s in arms.items()}
        return build_trajectory(
            self.spec, arms, frames,
            source_id=hashlib.sha256(f"{digest}/{name}".encode()).hexdigest(),
            task=self.task or str(env_args.get("env_name") or self.path.stem),
            embodiment=self.embodiment,
            initial_gripper=self.initial_gripper,
            calibration=self.calibration,
            layout=int(name.rsplit("_", 1)[1]) if name.rsplit("_", 1)[-1].isdigit() else index,
            success=bool(g.attrs.get("success", True)),
            meta={"importer": "robomimic", "path": str(self.path), "demo": name, "file_sha256": digest,
                  "env_name": env_args.get("env_name"), "targets": targets, "next_obs": with_next},
        )


# --------------------------------------------------------------------------------------------------
# LeRobot
# --------------------------------------------------------------------------------------------------


def _jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _arrow_column(table: Any, key: str) -> np.ndarray:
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


def read_video_frames(path: str | Path, start_s: float, count: int, fps: float) -> list[np.ndarray]:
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


def _decode_image(value: Any, key: str) -> np.ndarray:
    import cv2

    data = value.get("bytes") if isinstance(value, Mapping) else value
    if not data:
        raise DemoImportError(
            f"image feature {key!r} stores a path, not bytes; only embedded images are read."
        )
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DemoImportError(f"image feature {key!r} holds bytes that do not decode as an image.")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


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
        info = json.loads(path.read_text())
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
            table = table.filter(pc.equal(table["episode_index"], e))
        if "frame_index" in table.column_names:
            table = table.sort_by("frame_index")
        n = table.num_rows
        where = f"{self.path} episode {e}"
        if v3:
            expected = int(episode["dataset_to_index"]) - int(episode["dataset_from_index"])
        else:
            expected = episode.get("length")
        if expected is not None and int(expected) != n:
            raise DemoImportError(
                f"{where}: {n} rows in {data_path.name}, the episode metadata says {expected}."
            )

        def read(selector: str) -> np.ndarray:
            key, idx = parse_selector(selector)
            if key not in table.column_names:
                raise DemoImportError(
                    f"{where} has no feature {key!r} (its columns: {', '.join(table.column_names)}); "
                    f"fix the selector {selector!r}."
                )
            return _columns(_arrow_column(table, key), idx, selector)

        arms = {arm: _read_arm(fl, read, n, n - 1, where) for arm, fl in self.arm_fields.items()}

        fps = float(info.get("fps", self.spec.control_hz))
        first_ts = float(table["timestamp"][0].as_py()) if "timestamp" in table.column_names and n else 0.0
        frames: dict[str, list[np.ndarray]] = {}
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


__all__ = [
    "ORIENTATION_FORMATS",
    "ArmFields",
    "ArmSeries",
    "DemoImportError",
    "LeRobotSource",
    "RobomimicSource",
    "build_trajectory",
    "file_sha256",
    "gripper_targets",
    "orientation_to_quat",
    "parse_selector",
    "read_video_frames",
]
