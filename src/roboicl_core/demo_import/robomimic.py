"""robomimic HDF5 files as demonstrations (``demos=robomimic``)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..demos import Trajectory
from ..types import CameraCalibration, EmbodimentSpec, FloatArray, ImageArray
from .fields import (
    TARGET_MODES,
    ArmFields,
    DemoImportError,
    _arm_fields,
    _columns,
    _read_arm,
    build_trajectory,
    check_declared,
    checked_path,
    file_sha256,
    first_line,
    json_kind,
    parse_json,
    parse_selector,
)

#: What each refusal of a damaged file tells the user to do.
_REPAIR = "re-download or re-export the file"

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


def _flag(value: Any) -> bool:
    """An HDF5 attribute as one boolean (a missing or many-valued one counts as true)."""
    arr = np.asarray(value)
    return bool(arr.reshape(-1)[0]) if arr.size == 1 and arr.dtype.kind in "biuf" else True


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

    Options:
        path: the .hdf5 file
        arms: per arm {ee_position: obs/..., joints: ..., gripper: ...}; null: robosuite's keys
        cameras: {camera: obs key}; null: obs/<camera>_image
        targets: auto | absolute | next_observation
        absolute_frame: the frame absolute targets are given in (auto: from the file)
        flip_images: robosuite stores frames upside down
        filter_key: a mask/ filter key (e.g. train)
        demos: the demo names to read; null: all
        initial_gripper: the gripper target before the first recorded one
        calibration: per camera intrinsics/extrinsics; null: none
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
        import h5py

        data = f.get("data")
        if data is None:
            raise DemoImportError(f"{self.path} has no /data group; it is not a robomimic dataset.")
        if not isinstance(data, h5py.Group):
            raise DemoImportError(f"{self.path}: /data is a dataset, not a group; it is not a robomimic dataset.")
        if self.demos is not None:
            names = [str(n) for n in self.demos]
        elif self.filter_key is not None:
            names = self._masked(f)
        else:
            names = sorted(data.keys(), key=lambda n: (len(n), n))
        missing = [n for n in names if n not in data]
        if missing:
            raise DemoImportError(f"{self.path} has no demonstrations {missing[:5]}.")
        if self.count is not None:
            if len(names) < self.count:
                raise DemoImportError(
                    f"{self.path} holds {len(names)} demonstrations, {self.count} requested; lower the shots."
                )
            names = names[: self.count]
        for name in names:
            if not isinstance(data[name], h5py.Group):
                raise DemoImportError(
                    f"{self.path}:/data/{name} is a dataset, not a group; a robomimic demonstration is a "
                    f"group of datasets: {_REPAIR}."
                )
        return names

    def _masked(self, f: Any) -> list[str]:
        """The demonstration names of ``mask/<filter_key>``."""
        import h5py

        mask = f.get("mask")
        have = sorted(mask.keys()) if isinstance(mask, h5py.Group) else []
        if self.filter_key not in have:
            raise DemoImportError(f"{self.path} has no filter key {self.filter_key!r} (it has {have}).")
        ds = mask[self.filter_key]
        where = f"{self.path}:/mask/{self.filter_key}"
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "SUO":
            kind = "a group" if isinstance(ds, h5py.Group) else f"{ds.dtype} values"
            raise DemoImportError(f"{where} is {kind}, not a dataset of demonstration names: {_REPAIR}.")
        check_declared(ds.shape, 1, "names", where)
        try:
            return [n.decode() if isinstance(n, bytes) else str(n) for n in np.asarray(ds[()]).reshape(-1)]
        except UnicodeDecodeError:
            raise DemoImportError(f"{where} holds a name that is not UTF-8: {_REPAIR}.") from None

    def _env_args(self, f: Any) -> dict[str, Any]:
        """``/data``'s ``env_args`` attribute: a JSON object (the environment and controller)."""
        where = f"{self.path}: the /data attribute env_args"
        fix = f"repair the attribute or {_REPAIR}"
        raw = f["data"].attrs.get("env_args", "{}")
        if isinstance(raw, (bytes, np.bytes_)):
            try:
                raw = bytes(raw).decode("utf-8")
            except UnicodeDecodeError as exc:
                raise DemoImportError(f"{where} is not UTF-8 text (byte {exc.start}); {fix}.") from None
        if not isinstance(raw, str):
            raise DemoImportError(f"{where} is {type(raw).__name__}, not JSON text; {fix}.")
        env_args: dict[str, Any] = parse_json(raw or "{}", where, fix)
        kwargs = env_args.get("env_kwargs")
        if kwargs is not None and not isinstance(kwargs, dict):
            raise DemoImportError(f"{where}: env_kwargs is a JSON {json_kind(kwargs)}, not a JSON object; {fix}.")
        return env_args

    def trajectories(self) -> Iterator[Trajectory]:
        import h5py

        # stat first: h5py would block on a FIFO, and hashing a device could never end.
        checked_path(self.path, "robomimic file", "check the source's `path` (demos.path=...)")
        try:
            f = h5py.File(self.path, "r")
        except OSError as exc:
            raise DemoImportError(
                f"{self.path} is not a readable HDF5 file ({first_line(exc)}); it is empty, truncated or of "
                f"another format: {_REPAIR}."
            ) from None
        with f:
            try:
                names = self._demo_names(f)
                env_args = self._env_args(f)
                digest = file_sha256(self.path)
                for index, name in enumerate(names):
                    yield self._read(f["data"][name], name, index, env_args, digest)
            except (OSError, KeyError, RuntimeError) as exc:  # h5py's errors for a damaged object or chunk
                raise DemoImportError(
                    f"{self.path}: reading failed ({first_line(exc)}); the file is damaged: {_REPAIR}."
                ) from None

    def _read(self, g: Any, name: str, index: int, env_args: Mapping[str, Any], digest: str) -> Trajectory:
        import h5py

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
                f"import it with targets='next_observation' (demos.targets=next_observation) or name the target "
                f"columns in demos.arms."
            )
        obs_keys = {
            s for fl in arm_fields.values()
            for s in (fl.ee_position, fl.ee_orientation, fl.joints, fl.base_position, fl.base_orientation)
            if s is not None
        } | set(self.cameras.values())
        obs_keys = {parse_selector(s)[0] for s in obs_keys}

        def dataset(key: str, images: bool = False) -> Any:
            """``key``'s dataset, its type and declared size checked before any of it is read."""
            if key not in g:
                have = sorted(g["obs"].keys()) if isinstance(g.get("obs"), h5py.Group) else []
                raise DemoImportError(
                    f"{where} has no {key!r} (its obs keys: {', '.join(have) or 'none'}); map the right key "
                    f"with demos.arms / demos.cameras."
                )
            ds = g[key]
            if not isinstance(ds, h5py.Dataset):
                raise DemoImportError(
                    f"{where}/{key} is a group, not a dataset; map the right key with demos.arms / demos.cameras."
                )
            if ds.ndim == 0:
                raise DemoImportError(f"{where}/{key} is a scalar, not an array of rows: {_REPAIR}.")
            if images and (ds.ndim != 4 or ds.shape[-1] != 3 or ds.dtype != np.uint8):
                raise DemoImportError(f"{where}:{key} is {ds.dtype} {ds.shape}, not (N, H, W, 3) uint8.")
            if ds.dtype.kind not in "biuf":
                raise DemoImportError(f"{where}/{key} holds {ds.dtype} values, not numeric ones: {_REPAIR}.")
            check_declared(ds.shape, ds.dtype.itemsize, key, where)
            return ds

        samples = dataset("actions").shape[0]
        # next_obs holds the observation after the last action: with it, every action row is kept.
        with_next = all(
            not k.startswith("obs/") or ("next_" + k) in g for k in obs_keys
        ) and "next_obs" in g
        n = samples + 1 if with_next else samples
        rows = n - 1
        if n < 2:
            raise DemoImportError(
                f"{where} has {n} observation(s); a demonstration needs at least 2: leave it out with the "
                f"source's `demos` or `filter_key`."
            )

        def rows_of(key: str, images: bool = False) -> Any:
            """All of ``key``'s rows, and with next_obs the observation after the last one."""
            ds = dataset(key, images)
            values = np.asarray(ds[()])
            if with_next and key.startswith("obs/"):
                nxt = dataset("next_" + key, images)
                if nxt.shape[0] == 0:
                    raise DemoImportError(
                        f"{where}/next_{key} holds no rows; it must end with the observation after the last "
                        f"action: {_REPAIR}."
                    )
                if nxt.shape[1:] != ds.shape[1:]:
                    raise DemoImportError(
                        f"{where}/next_{key} rows have shape {nxt.shape[1:]}, {key!r} rows {ds.shape[1:]}: {_REPAIR}."
                    )
                values = np.concatenate([values, np.asarray(nxt[-1:])])
            return values

        def read(selector: str) -> FloatArray:
            key, idx = parse_selector(selector)
            return _columns(rows_of(key), idx, selector, where)

        arms = {arm: _read_arm(fl, read, n, rows, where) for arm, fl in arm_fields.items()}
        frames: dict[str, list[ImageArray]] = {}
        for cam, key in self.cameras.items():
            images = rows_of(key, images=True)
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
            success=_flag(g.attrs.get("success", True)),
            meta={"importer": "robomimic", "path": str(self.path), "demo": name, "file_sha256": digest,
                  "env_name": env_args.get("env_name"), "targets": targets, "next_obs": with_next},
            where=where,
        )
