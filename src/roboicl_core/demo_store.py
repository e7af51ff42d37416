"""Demonstrations on disk: record scripted-expert trajectories into HDF5 and read them back.

The file layout follows robomimic so its users recognise it::

    /data                       attrs: env_args (JSON: embodiment, task), total
    /data/demo_N                attrs: num_samples, task, layout, seed, success, source_id,
                                       content_sha256, calibration (JSON), provenance (JSON)
        actions                 (N-1, d_a) executed world-frame increments (row f: obs f -> f+1)
        targets/<arm>_pose      (N-1, 7) absolute commanded EE targets [x,y,z,qw,qx,qy,qz]
        targets/<arm>_gripper   (N-1,)   absolute gripper targets
        obs/<key>               (N, .)   proprioception (``left_ee_pose``, ``arm_joint_state``, ...)
        obs/<camera>_jpeg       (N,)     per-camera JPEG bytes (variable length)
        states                  (N, k)   simulator state per observation, when the embodiment gives
                                         it (MuJoCo [time, qpos, qvel]); then attrs model_file (its
                                         MJCF) and env_args (JSON: how robomimic builds it)

Every demonstration carries a SHA-256 of its content; a demo whose data no longer matches its hash
is refused with a message that says how to re-record it.

Crash safety: an append copies the file, writes the new demonstration into the copy, flushes it to
disk and renames it over the original (``os.replace`` is atomic), so a kill at any moment leaves
either the old file or the new one, never a torn one; a stale copy is removed by the next append.
Appends and the check-record-append of ``ensure_demonstrations`` hold an exclusive lock on
``<task>.hdf5.lock`` (``fcntl.flock``), so concurrent recorders take turns instead of recording the
same layout twice. New demonstrations are named one past the highest stored index, so a deleted
group never makes a name collide. A file that cannot be opened is reported with its path, what is
wrong and the command that fixes it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# demo_import reads h5py, pyarrow and imageio only inside its sources, so this import stays light.
from .demo_import import LeRobotSource, RobomimicSource
from .demos import Trajectory
from .horizon import horizon_for
from .types import ArmCommand, ArmState, CameraCalibration, EmbodimentSpec, FloatArray, RobotState, TaskSpec


class DemoIntegrityError(ValueError):
    """A stored demonstration does not match its content hash."""


class DemoStoreError(LookupError):
    """The store cannot provide what was asked (missing file, too few demonstrations)."""


def _calib_to_json(calibration: dict[str, CameraCalibration]) -> str:
    return json.dumps(
        {
            name: {
                "intrinsics": np.asarray(c.intrinsics, float).tolist(),
                "camera_to_world": np.asarray(c.camera_to_world, float).tolist(),
                "width": c.width,
                "height": c.height,
            }
            for name, c in calibration.items()
        },
        sort_keys=True,
    )


def _calib_from_json(text: str) -> dict[str, CameraCalibration]:
    data = json.loads(text or "{}")
    return {
        name: CameraCalibration(
            name, np.asarray(c["intrinsics"]), np.asarray(c["camera_to_world"]), c["width"], c["height"]
        )
        for name, c in data.items()
    }


HASHED_ATTRS = ("task", "layout", "seed", "success", "source_id", "calibration")
"""Demonstration attributes covered by the content hash (the rest is provenance)."""
SIM_ATTRS = ("model_file", "env_args")
"""Attributes of a demonstration recorded with its simulator's states (robomimic's names), hashed
when present, so that stores written before them keep their hashes."""


def content_sha256(arrays: Mapping[str, FloatArray], frames: Mapping[str, Sequence[bytes]],
                   attrs: dict[str, Any] | None = None) -> str:
    """Hash of a demonstration's numeric data, JPEG frames and identifying attributes."""
    h = hashlib.sha256()
    if attrs is not None:
        h.update(json.dumps({k: attrs[k] for k in HASHED_ATTRS}, sort_keys=True).encode())
        for key in SIM_ATTRS:
            if attrs.get(key):
                h.update(key.encode())
                h.update(str(attrs[key]).encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[key], dtype=np.float64))
        h.update(key.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    for cam in sorted(frames):
        h.update(cam.encode())
        for jpeg in frames[cam]:
            h.update(len(jpeg).to_bytes(8, "little"))
            h.update(bytes(jpeg))
    return h.hexdigest()


def _trajectory_arrays(traj: Trajectory, spec: EmbodimentSpec) -> dict[str, FloatArray]:
    arrays: dict[str, FloatArray] = {"actions": np.asarray(traj.actions, dtype=np.float64)}
    if traj.sim_states is not None:  # robomimic's name for the per-step simulator states
        arrays["states"] = np.asarray(traj.sim_states, dtype=np.float64)
    for arm in spec.arms:
        p = arm.state_prefix
        arrays[f"obs/{p}arm_joint_state"] = np.stack([s.arms[arm.name].joints for s in traj.states])
        arrays[f"obs/{p}ee_joint_state"] = np.array([[s.arms[arm.name].gripper] for s in traj.states])
        arrays[f"obs/{p}ee_pose"] = np.stack([s.arms[arm.name].ee_pose for s in traj.states])
        if traj.targets is not None:
            arrays[f"targets/{arm.name}_pose"] = np.stack([t[arm.name].pose for t in traj.targets])
            arrays[f"targets/{arm.name}_gripper"] = np.array([t[arm.name].gripper for t in traj.targets])
    return arrays


def _sim_attrs(traj: Trajectory) -> dict[str, str]:
    """The simulator model and how to build it, as stored attributes (none when not recorded)."""
    out = {}
    if traj.sim_model:
        out["model_file"] = traj.sim_model
    if traj.sim_env:
        out["env_args"] = json.dumps(traj.sim_env, sort_keys=True)
    return out


@contextlib.contextmanager
def _replacing(path: Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` that replaces it atomically (fsynced) when the block succeeds."""
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _repair_hint(path: Path) -> str:
    """The two fixes for a damaged store file: keep its good demonstrations, or start it over."""
    embodiment, task = path.parent.name, path.stem
    return (f"Keep its good demonstrations with `python -m roboicl_core record embodiment={embodiment} "
            f"task={task} +repair=true`, or remove it (`rm '{path}'`) to record again on the next run.")


def _demo_names(data: Any) -> list[str]:
    """``demo_N`` group names in index order (other names are ignored)."""
    names = [n for n in data.keys() if n.startswith("demo_") and n[5:].isdigit()]
    return sorted(names, key=lambda n: int(n[5:]))


class DemoStore:
    """One HDF5 file per (embodiment, task) under ``root``."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(os.path.expanduser(str(root)))

    def path(self, embodiment: str, task: str) -> Path:
        return self.root / embodiment / f"{task}.hdf5"

    @contextlib.contextmanager
    def locked(self, embodiment: str, task: str) -> Iterator[None]:
        """Hold the store's exclusive lock for ``embodiment/task`` (other recorders wait)."""
        import fcntl

        path = self.path(embodiment, task)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(path.with_name(path.name + ".lock"), "a")
        except OSError as exc:
            raise DemoStoreError(
                f"cannot use the demonstration store at {path.parent} ({exc.strerror or exc}); point "
                "ROBOICL_DEMO_STORE (or demo_store=...) at a writable directory."
            ) from None
        with handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    @contextlib.contextmanager
    def _open(self, path: Path) -> Iterator[Any]:
        """The store file opened for reading, or a ``DemoStoreError`` that says how to repair it."""
        import h5py

        if path.is_dir():
            raise DemoStoreError(f"{path} is a directory, not a demonstration file; move it away.")
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise DemoStoreError(
                f"{path} is damaged and cannot be read ({str(exc).splitlines()[0][:160]}). "
                f"{_repair_hint(path)}"
            ) from None
        with f:
            yield f

    def count(self, embodiment: str, task: str) -> int:
        path = self.path(embodiment, task)
        if not path.exists():
            return 0
        with self._open(path) as f:
            return len(_demo_names(f["data"])) if "data" in f else 0

    def layouts(self, embodiment: str, task: str) -> list[int]:
        """The layouts of the stored demonstrations, in store order."""
        path = self.path(embodiment, task)
        if not path.exists():
            return []
        with self._open(path) as f:
            data = f.get("data")
            if data is None:
                return []
            return [int(data[n].attrs["layout"]) for n in _demo_names(data)]

    def append(self, traj: Trajectory, spec: EmbodimentSpec, provenance: dict[str, Any] | None = None) -> str:
        """Write one trajectory as the next ``demo_N``, atomically; returns its content hash."""
        with self.locked(traj.embodiment, traj.task):
            return self._append_locked(traj, spec, provenance)

    def _append_locked(self, traj: Trajectory, spec: EmbodimentSpec, provenance: dict[str, Any] | None) -> str:
        import h5py

        path = self.path(traj.embodiment, traj.task)
        arrays = _trajectory_arrays(traj, spec)
        hashed = {"task": traj.task, "layout": int(traj.layout), "seed": int(traj.seed),
                  "success": bool(traj.success), "source_id": traj.source_id,
                  "calibration": _calib_to_json(traj.calibration), **_sim_attrs(traj)}
        digest = content_sha256(arrays, traj.frames, hashed)
        for stale in path.parent.glob(f"{path.name}.tmp-*"):  # left by a killed append (we hold the lock)
            stale.unlink(missing_ok=True)
        if path.exists():
            with self._open(path):  # a damaged file is reported, not copied
                pass
        with _replacing(path) as tmp:
            if path.exists():
                shutil.copyfile(path, tmp)
            self._write_demo(h5py, tmp, traj, spec, arrays, digest, provenance)
        return digest

    @staticmethod
    def _write_demo(h5py: Any, target: Path, traj: Trajectory, spec: EmbodimentSpec,
                    arrays: dict[str, FloatArray], digest: str, provenance: dict[str, Any] | None) -> None:
        with h5py.File(target, "a") as f:
            data = f.require_group("data")
            data.attrs["env_args"] = json.dumps(
                {"embodiment": traj.embodiment, "task": traj.task, "action_dim": spec.action_dim,
                 "control_hz": spec.control_hz, "cameras": list(spec.camera_names),
                 "action_space": "world_ee_delta"}
            )
            names = _demo_names(data)
            name = f"demo_{int(names[-1][5:]) + 1 if names else 0}"
            g = data.create_group(name)
            for key, arr in arrays.items():
                g.create_dataset(key, data=arr)
            vlen = h5py.vlen_dtype(np.uint8)
            for cam, jpegs in traj.frames.items():
                ds = g.create_dataset(f"obs/{cam}_jpeg", (len(jpegs),), dtype=vlen)
                for i, jpeg in enumerate(jpegs):
                    ds[i] = np.frombuffer(bytes(jpeg), dtype=np.uint8)
            g.attrs.update(
                num_samples=len(traj.actions), task=traj.task, layout=traj.layout, seed=traj.seed,
                success=bool(traj.success), source_id=traj.source_id, content_sha256=digest,
                calibration=_calib_to_json(traj.calibration),
                provenance=json.dumps(provenance or {}, default=str),
                meta=json.dumps(traj.meta or {}, default=str),
                **_sim_attrs(traj),
            )
            data.attrs["total"] = int(sum(data[k].attrs["num_samples"] for k in _demo_names(data)))

    def repair(self, embodiment: str, task: str) -> tuple[list[str], list[str]]:
        """Keep the demonstrations that read back and match their hash; drop the rest, atomically.

        Returns ``(kept, dropped)`` demonstration names (names are kept, so later appends continue
        past the highest). A file HDF5 cannot open at all is moved aside to ``<file>.damaged``
        (nothing in it can be trusted) and everything is re-recorded on the next use.
        """
        import h5py

        path = self.path(embodiment, task)
        with self.locked(embodiment, task):
            if not path.exists():
                return [], []
            try:
                src = h5py.File(path, "r")
            except OSError:
                os.replace(path, path.with_name(path.name + ".damaged"))
                return [], ["(whole file)"]
            kept, dropped = [], []
            with _replacing(path) as tmp, src, h5py.File(tmp, "w") as dst:
                data = src.get("data")
                out = dst.create_group("data")
                if data is not None:
                    for key, value in data.attrs.items():
                        out.attrs[key] = value
                    for name in _demo_names(data):
                        try:
                            _verified(data[name], path, name)
                        except (DemoIntegrityError, KeyError, OSError, RuntimeError, TypeError, ValueError):
                            dropped.append(name)
                            continue
                        src.copy(data[name], out, name=name)
                        kept.append(name)
                out.attrs["total"] = int(sum(out[k].attrs["num_samples"] for k in kept))
        return kept, dropped

    def load(self, embodiment: str, task: str, spec: EmbodimentSpec, count: int | None = None) -> list[Trajectory]:
        """The first ``count`` demonstrations, each checked against its content hash."""
        path = self.path(embodiment, task)
        if not path.exists():
            raise DemoStoreError(
                f"no demonstrations for {embodiment}/{task} at {path}; record them with "
                f"`python -m roboicl_core record embodiment={embodiment} task={task} episodes=N`."
            )
        out = []
        with self._open(path) as f:
            if "data" not in f:
                raise DemoStoreError(
                    f"{path} holds no /data group (not a RoboICL demonstration file). "
                    f"{_repair_hint(path)}"
                )
            names = _demo_names(f["data"])
            if count is not None and len(names) < count:
                raise DemoStoreError(
                    f"{path} holds {len(names)} demonstrations, {count} requested; record more with "
                    f"`python -m roboicl_core record embodiment={embodiment} task={task} episodes={count}`."
                )
            for name in names[:count]:
                try:
                    out.append(_read_demo(f["data"][name], path, name, embodiment, spec))
                except (KeyError, OSError, TypeError) as exc:
                    raise DemoIntegrityError(
                        f"{path}:/data/{name} is incomplete or unreadable ({exc}). {_repair_hint(path)}"
                    ) from None
        return out


def _verified(g: Any, path: Path, name: str) -> tuple[dict[str, FloatArray], dict[str, list[bytes]]]:
    """One stored demonstration's arrays and frames, checked against its content hash."""
    arrays: dict[str, FloatArray] = {}
    frames: dict[str, list[bytes]] = {}

    def visit(key: str, obj: Any) -> None:
        if not hasattr(obj, "shape"):
            return
        if key.endswith("_jpeg"):
            frames[key[len("obs/"):-len("_jpeg")]] = [bytes(np.asarray(x, dtype=np.uint8)) for x in obj[()]]
        else:
            arrays[key] = np.asarray(obj[()])

    g.visititems(visit)
    attrs = {k: g.attrs.get(k) for k in (*HASHED_ATTRS, *SIM_ATTRS)}
    attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in attrs.items()}
    attrs["layout"], attrs["seed"] = int(attrs["layout"]), int(attrs["seed"])
    attrs["success"] = bool(attrs["success"])
    attrs["task"], attrs["source_id"] = str(attrs["task"]), str(attrs["source_id"])
    digest = content_sha256(arrays, frames, attrs)
    if digest != g.attrs["content_sha256"]:
        raise DemoIntegrityError(
            f"{path}:/data/{name} fails its content hash (stored {g.attrs['content_sha256'][:12]}…, "
            f"computed {digest[:12]}…): the file was modified or corrupted. {_repair_hint(path)}"
        )
    return arrays, frames


def _read_demo(g: Any, path: Path, name: str, embodiment: str, spec: EmbodimentSpec) -> Trajectory:
    arrays, frames = _verified(g, path, name)
    n = len(arrays[f"obs/{spec.arms[0].state_prefix}ee_pose"])
    states = [
        RobotState(
            {
                arm.name: ArmState(
                    joints=arrays[f"obs/{arm.state_prefix}arm_joint_state"][i],
                    gripper=float(arrays[f"obs/{arm.state_prefix}ee_joint_state"][i][0]),
                    ee_pose=arrays[f"obs/{arm.state_prefix}ee_pose"][i],
                )
                for arm in spec.arms
            }
        )
        for i in range(n)
    ]
    targets = None
    if f"targets/{spec.arms[0].name}_pose" in arrays:
        targets = [
            {
                arm.name: ArmCommand(
                    arrays[f"targets/{arm.name}_pose"][i], float(arrays[f"targets/{arm.name}_gripper"][i])
                )
                for arm in spec.arms
            }
            for i in range(len(arrays["actions"]))
        ]
    return Trajectory(
        source_id=str(g.attrs["source_id"]),
        task=str(g.attrs["task"]),
        embodiment=embodiment,
        states=states,
        actions=arrays["actions"],
        targets=targets,
        frames=frames,
        calibration=_calib_from_json(g.attrs.get("calibration", "{}")),
        layout=int(g.attrs["layout"]),
        seed=int(g.attrs["seed"]),
        success=bool(g.attrs["success"]),
        meta=json.loads(g.attrs.get("meta", "{}")),
        sim_states=arrays.get("states"),
        sim_model=str(g.attrs["model_file"]) if "model_file" in g.attrs else None,
        sim_env=json.loads(g.attrs["env_args"]) if "env_args" in g.attrs else None,
    )


RECORDING_ENDINGS = ("success", "step_limit", "refusal")
"""How a recording ends (``Trajectory.meta["ended_by"]``): the task succeeded, the step limit came,
or the executor refused a row (``meta["refusal"]`` says why; what ran before it is kept)."""


def recording_rows(expert: Any, step_limit: int) -> int:
    """Rows per recorded chunk: the expert's ``record_rows`` (1 when it declares none).

    ``record_rows = "horizon"`` records H-row chunks, H from the step limit as an episode takes it;
    an integer is used as is. The default, 1, re-bases every row on the observed pose.
    """
    rows = getattr(expert, "record_rows", 1)
    if rows == "horizon":
        return horizon_for(step_limit)
    if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
        raise DemoStoreError(
            f"{type(expert).__name__}.record_rows={rows!r} is not valid; use 1 (one row per chunk), "
            f"'horizon' (H-row chunks, as an episode runs) or an integer >= 1."
        )
    return rows


def record_demonstration(embodiment: Any, task: TaskSpec, layout: int, seed: int,
                         step_limit: int | None = None) -> Trajectory:
    """Run the scripted expert through the core executor, rendering every step.

    The expert plans ``recording_rows`` rows at a time and the executor runs them as it runs a
    model's chunk: targets accumulate on the commanded poses within a chunk and each chunk starts
    from the observed pose. The recording ends at success, at the step limit, or at a row the
    guards refuse; ``meta`` records which (``ended_by``, ``refusal``) and the score.
    """
    from .execution import Executor, refusal_summary
    from .images import encode_jpeg
    from .types import ActionChunk

    spec = embodiment.spec.for_task(task)
    limit = step_limit or task.step_limit
    obs = embodiment.reset(task, layout, seed)
    expert = embodiment.expert()
    expert.reset()
    chunk_rows = recording_rows(expert, limit)
    executor = Executor(embodiment, spec, chunk_rows, tracking_guard=False)
    # Simulator states, when the embodiment can give them (an optional privileged extra with
    # sim_model() and sim_env(), as robosuite's Franka has), for robomimic replay.
    sim_state = getattr(embodiment, "sim_state", None)
    sim_states = [sim_state()] if sim_state is not None else None
    states = [obs.state]
    frames: dict[str, list[bytes]] = {c: [encode_jpeg(obs.images[c])] for c in spec.camera_names}
    actions: list[FloatArray] = []
    targets: list[dict[str, ArmCommand]] = []
    success = embodiment.progress().success
    refusal: str | None = None

    def record_step(step: int) -> bool:
        """After each executed step: the rendered observation, and whether the recording is over."""
        nonlocal obs, success
        obs = embodiment.observe(render=True)
        states.append(obs.state)
        if sim_state is not None and sim_states is not None:
            sim_states.append(sim_state())
        for c in spec.camera_names:
            frames[c].append(encode_jpeg(obs.images[c]))
        success = embodiment.progress().success
        return success or step >= limit

    while obs.step < limit and not success:
        rows = np.asarray(expert.plan(chunk_rows), dtype=float)[:chunk_rows]
        result = executor.execute(ActionChunk(rows, "expert"), obs, max_steps=limit - obs.step,
                                  should_stop=record_step)
        actions.extend(rows[: result.receipt.executed_steps])
        targets.extend(dict(s.commands) for s in result.steps)
        if result.rejected or result.receipt.executed_steps == 0:
            # The expert asked for something the guards refuse: keep what was recorded, say why.
            refusal = refusal_summary(result.receipt.to_json())
            break
    ended_by = "success" if success else "refusal" if refusal is not None else "step_limit"
    source = hashlib.sha256(
        f"{spec.name}/{task.name}/layout{layout}/seed{seed}/{len(actions)}".encode()
    ).hexdigest()
    meta: dict[str, Any] = {"score": embodiment.progress().score, "recorder": "scripted_expert",
                            "ended_by": ended_by}
    if refusal is not None:
        meta["refusal"] = refusal
    if chunk_rows > 1:
        meta["chunk_rows"] = chunk_rows
    return Trajectory(
        source_id=source,
        task=task.name,
        embodiment=spec.name,
        states=states,
        actions=np.asarray(actions, dtype=float).reshape(-1, spec.action_dim),
        targets=targets,
        frames=frames,
        calibration=embodiment.calibration(),
        layout=layout,
        seed=seed,
        success=bool(success),
        meta=meta,
        sim_states=np.asarray(sim_states) if sim_states is not None else None,
        sim_model=embodiment.sim_model() if sim_states is not None else None,
        sim_env=embodiment.sim_env() if sim_states is not None else None,
    )


def describe_recording(traj: Trajectory, step_limit: int) -> str:
    """One failed (or successful) recording in a phrase: its layout, score and how it ended."""
    meta = traj.meta or {}
    steps = len(traj.actions)
    how = {
        "success": f"succeeded after {steps} steps",
        "step_limit": f"reached the step limit of {step_limit} steps",
        "refusal": f"ended at step {steps} by a refused row: {meta.get('refusal')}",
    }.get(str(meta.get("ended_by")), f"ended after {steps} steps")
    return f"layout {traj.layout}: score {meta.get('score')}, {how}"


def ensure_demonstrations(store: DemoStore, embodiment_factory: Callable[[], Any], task: TaskSpec,
                          count: int, seed: int = 0, max_attempts: int | None = None,
                          progress: bool = True, step_limit: int | None = None) -> None:
    """Record successful demonstrations until the store holds ``count`` for ``task``.

    ``step_limit`` (default: the task's) bounds each recording. The store's lock is held
    throughout, so a second recorder of the same task waits and then finds the demonstrations this
    one recorded instead of recording the same layouts again. When too few succeed, the error names
    each layout tried, its score and how its recording ended.
    """
    if store.count(task.embodiment, task.name) >= count:
        return
    with store.locked(task.embodiment, task.name):
        _record_missing(store, embodiment_factory, task, count, seed, max_attempts, progress,
                        step_limit or task.step_limit)


def _record_missing(store: DemoStore, embodiment_factory: Callable[[], Any], task: TaskSpec,
                    count: int, seed: int, max_attempts: int | None, progress: bool, step_limit: int) -> None:
    have = store.count(task.embodiment, task.name)
    if have >= count:
        return
    from tqdm import tqdm

    from .artifacts import provenance as run_provenance

    embodiment = embodiment_factory()
    attempts = max_attempts or 4 * count
    bar = tqdm(total=count, initial=have, desc=f"recording {task.name} demonstrations",
               disable=not progress, unit="demo")
    failed: list[Trajectory] = []
    try:
        # Continue after the last stored layout: layouts whose recording failed leave holes, so the
        # count alone would record a stored layout again (a duplicate source in the TRAIN bundle).
        stored = [layout - task.demo_layout_offset for layout in store.layouts(task.embodiment, task.name)]
        index = max([have, *(i + 1 for i in stored)])
        tried = 0
        while have < count and tried < attempts:
            layout = task.demo_layout(index)
            traj = record_demonstration(embodiment, task, layout, seed, step_limit=step_limit)
            index += 1
            tried += 1
            if not traj.success:
                failed.append(traj)
                continue
            store._append_locked(traj, embodiment.spec, run_provenance())
            have += 1
            bar.update(1)
    finally:
        bar.close()
        embodiment.close()
    if have < count:
        endings = {str((t.meta or {}).get("ended_by")) for t in failed}
        fixes = ["ask for fewer shots"]
        if "step_limit" in endings:
            fixes.append("raise the step limit (`record ... step_limit=N`)")
        fixes.append("fix the expert")
        raise DemoStoreError(
            f"the scripted expert succeeded on only {have} of {tried} demonstration layouts of "
            f"{task.embodiment}/{task.name} ({'; '.join(describe_recording(t, step_limit) for t in failed)}); "
            f"{', '.join(fixes[:-1])} or {fixes[-1]}."
        )


class HDF5DemoSource:
    """``DemoSource`` over our own HDF5 store (``demos=hdf5 demos.root=DIR``: another store than ``demo_store``).

    Options:
        root: the store's folder (holds <embodiment>/<task>.hdf5)
    """

    name = "hdf5"

    def __init__(self, root: str, embodiment: str, task: str, spec: EmbodimentSpec,
                 count: int | None = None) -> None:
        self.store = DemoStore(root)
        self.embodiment, self.task, self.spec, self.count = embodiment, task, spec, count

    def trajectories(self) -> Iterator[Trajectory]:
        yield from self.store.load(self.embodiment, self.task, self.spec, self.count)


SOURCES: dict[str, Callable[..., Any]] = {
    "hdf5": HDF5DemoSource,
    "robomimic": RobomimicSource,
    "lerobot": LeRobotSource,
}
