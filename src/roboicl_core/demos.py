"""Demonstration context (TRAIN): recorded trajectories, synthetic receipts and the TRAIN bundle.

From each recorded trajectory we keep J non-overlapping windows of H recorded action rows. Each
window becomes one TRAIN interaction in the shared grammar: start observation, the recorded rows as
an ``act`` call, a synthetic receipt (marked ``source: TRAIN``, with the recorded result state),
and the result observation. Omitted stretches are explicit ``<TRAJECTORY_GAP>`` records.

Which windows are kept is ``windows.py``'s job (the paper's window rules); this module turns them
into TRAIN interactions. Source rows are never clipped or rewritten, only rounded to 6 decimals.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from .geometry import accumulate_pose, pose_delta
from .grammar import act_arguments, execution_receipt, plain_state, tracking_json
from .images import EncodedImage, ImageCache
from .types import (
    WINDOW_METHODS,
    ArmCommand,
    CameraCalibration,
    EmbodimentSpec,
    FloatArray,
    RobotState,
    TrajectoryGap,
)
from .windows import (
    WindowSelectionError,
    select_windows,
    select_windows_gripper_events,
    select_windows_terminal_fallback,
    valid_rows,
    valid_starts,
)

ROW_DECIMALS = 6

METHODS = WINDOW_METHODS


# --------------------------------------------------------------------------------------------------
# Recorded trajectories
# --------------------------------------------------------------------------------------------------


class DemonstrationError(ValueError):
    """A demonstration whose shapes or numbers cannot be used; the message names it and the fix."""


@dataclass
class Trajectory:
    """One recorded demonstration: N observations and the N−1 action rows between them.

    ``actions[f]`` moves observation ``f`` to ``f+1`` (world-frame EE increments and absolute
    gripper targets, ``d_a`` wide); ``frames[camera]`` holds N JPEGs per camera.
    """

    source_id: str
    task: str
    embodiment: str
    states: list[RobotState]
    actions: FloatArray
    targets: list[dict[str, ArmCommand]] | None = None
    """Absolute commanded targets (N−1), when the recorder kept them; provenance only."""
    frames: dict[str, list[bytes]] = field(default_factory=dict)
    calibration: dict[str, CameraCalibration] = field(default_factory=dict)
    layout: int = 0
    seed: int = 0
    success: bool = True
    meta: dict[str, Any] = field(default_factory=dict)
    sim_states: FloatArray | None = None
    """``(N, k)`` simulator state at each observation (MuJoCo's flattened ``[time, qpos, qvel]``),
    when the embodiment records it; with ``sim_model`` what a robomimic replay sets."""
    sim_model: str | None = None
    """The simulator model those states belong to (robosuite's MJCF, robomimic's ``model_file``)."""
    sim_env: dict[str, Any] | None = None
    """How to build that simulator: robomimic's ``env_args`` (``env_name``, ``type``, ``env_kwargs``)."""

    @property
    def num_frames(self) -> int:
        return len(self.states)

    @property
    def episode_id(self) -> str:
        """16 hex digits naming this source in call ids and gaps."""
        return source_episode_id(self.source_id)

    def check(self, spec: EmbodimentSpec) -> None:
        """Shapes agree with each other and with the embodiment; raises ``ValueError`` naming the fix."""
        n = len(self.states)
        acts = np.asarray(self.actions)
        where = f"demonstration {self.source_id!r}"
        if n < 2:
            raise DemonstrationError(f"{where} has {n} observation(s); a demonstration needs at least 2.")
        if acts.shape != (n - 1, spec.action_dim):
            raise DemonstrationError(
                f"{where}: actions have shape {acts.shape}, expected ({n - 1}, {spec.action_dim}) "
                f"(N-1 rows of d_a numbers for N={n} observations of {spec.name!r})."
            )
        for cam in spec.cameras:
            got = len(self.frames.get(cam.name, ()))
            if got != n:
                raise DemonstrationError(
                    f"{where}: camera {cam.name!r} has {got} frames, expected {n} (one per observation); "
                    f"re-record the demonstration with every camera of {spec.name!r}."
                )
        if self.targets is not None and len(self.targets) != n - 1:
            raise DemonstrationError(f"{where}: {len(self.targets)} targets for {n - 1} action rows.")
        if self.sim_states is not None and len(self.sim_states) != n:
            raise DemonstrationError(f"{where}: {len(self.sim_states)} simulator states for {n} observations.")
        if not np.isfinite(acts).all():
            row = int(np.argwhere(~np.isfinite(acts))[0][0])
            raise DemonstrationError(f"{where}: action row {row} holds a non-finite number; re-record the "
                                     f"demonstrations (python -m roboicl_core record ...).")
        for t, state in enumerate(self.states):
            for arm, st in state.arms.items():
                if not (np.isfinite(st.joints).all() and np.isfinite(st.ee_pose).all() and np.isfinite(st.gripper)):
                    raise DemonstrationError(f"{where}: the state of arm {arm!r} at row {t} holds a non-finite "
                                             f"number; re-record the demonstrations (python -m roboicl_core record ...).")


def source_episode_id(source_id: str) -> str:
    return hashlib.sha256(source_id.encode("utf-8")).hexdigest()[:16]


def train_call_id(source_id: str, index: int, start: int) -> str:
    """``train_<sha256(source_id)[:16]>_<k>_<start>``."""
    return f"train_{source_episode_id(source_id)}_{int(index)}_{int(start)}"


# --------------------------------------------------------------------------------------------------
# TRAIN bundle
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainObservation:
    """A demonstration observation: state JSON and the mosaic JPEG of all cameras."""

    step: int
    state: dict[str, list[float]]
    image: EncodedImage
    end_of_example: bool = False


@dataclass(frozen=True)
class TrainBlock:
    """One selected window: recorded rows as an act call, its synthetic receipt, its endpoints."""

    index: int
    start: int
    end: int
    call_id: str
    rows: tuple[tuple[float, ...], ...]
    receipt: dict[str, Any]
    start_observation: TrainObservation
    result_observation: TrainObservation

    @property
    def arguments(self) -> str:
        """The act arguments: recorded rows unchanged, empty note."""
        return act_arguments(self.rows, "")


TrainRecord = TrainObservation | TrainBlock | TrajectoryGap


@dataclass(frozen=True)
class TrainEpisode:
    """One demonstration's records in request order (observations, blocks, gaps)."""

    source_id: str
    episode_id: str
    num_frames: int
    starts: tuple[int, ...]
    records: tuple[TrainRecord, ...]
    calibration: CameraCalibration | None
    terminal_gap: bool
    """True when the last block ends before the terminal frame, which is shown separately."""
    provenance: dict[str, Any]

    @property
    def blocks(self) -> tuple[TrainBlock, ...]:
        return tuple(r for r in self.records if isinstance(r, TrainBlock))

    @property
    def image_count(self) -> int:
        return sum(1 for r in self.records if isinstance(r, TrainObservation))


@dataclass(frozen=True)
class TrainBundle:
    """K demonstrations × J windows, fixed for a whole episode."""

    embodiment: str
    task: str
    horizon: int
    count: int
    method: str
    episodes: tuple[TrainEpisode, ...]
    provenance: dict[str, Any]

    @property
    def shots(self) -> int:
        return len(self.episodes)

    @property
    def image_count(self) -> int:
        """Observation images the TRAIN prefix holds (shared endpoints counted once)."""
        return sum(e.image_count for e in self.episodes)

    @property
    def terminal_images(self) -> int:
        return sum(1 for e in self.episodes if e.terminal_gap)

    @property
    def blocks(self) -> tuple[TrainBlock, ...]:
        return tuple(b for e in self.episodes for b in e.blocks)

    def records(self) -> Iterator[TrainRecord]:
        """Every record in request order, episodes separated by ``episode_boundary`` gaps."""
        for k, episode in enumerate(self.episodes):
            if k:
                yield TrajectoryGap(source="TRAIN", reason="episode_boundary", start=None, end=None)
            yield from episode.records


def _row_contract(rows: FloatArray, spec: EmbodimentSpec, where: str, start: int) -> None:
    """Selected rows must pass the LIVE numeric contract too (finite, grippers in [0, 1])."""
    if not np.all(np.isfinite(rows)):
        f = start + int(np.flatnonzero(~np.all(np.isfinite(rows), axis=1))[0])
        raise ValueError(f"{where}: action row {f} has a non-finite value; re-record the demonstration.")
    for i, arm in enumerate(spec.arms):
        g = rows[:, spec.arm_slice(i).start + 6]
        bad = np.flatnonzero((g < 0.0) | (g > 1.0))
        if bad.size:
            f = start + int(bad[0])
            raise ValueError(
                f"{where}: action row {f} sets arm {arm.name!r}'s gripper to {g[bad[0]]:.6g}, "
                f"outside [0, 1]; gripper targets are normalised openings. Fix the recorder's scaling."
            )


def _synthetic_receipt(
    spec: EmbodimentSpec, rows: FloatArray, start_state: RobotState, result_state: RobotState,
    start: int, horizon: int,
) -> dict[str, Any]:
    poses = {arm.name: np.asarray(start_state.arms[arm.name].ee_pose, dtype=float) for arm in spec.arms}
    executed: list[tuple[int, dict[str, ArmCommand]]] = []
    commands: dict[str, ArmCommand] = {}
    for i, row in enumerate(rows):
        commands = {}
        for a, arm in enumerate(spec.arms):
            block = row[spec.arm_slice(a)]
            poses[arm.name] = accumulate_pose(poses[arm.name], block[:6])
            commands[arm.name] = ArmCommand(poses[arm.name], float(block[6]))
        executed.append((start + i + 1, commands))
    receipt = execution_receipt(
        spec, start, executed, predicted_steps=horizon, dispatched_steps=horizon,
        latest_tracking=tracking_json(spec, commands, result_state), controller_events=None,
        sampled_steps=[start, start + horizon], terminal=None, source="TRAIN",
        result_state=plain_state(result_state.to_json(spec)),
    )
    return receipt.to_json()


def _target_rows(traj: Trajectory, spec: EmbodimentSpec) -> tuple[FloatArray, FloatArray]:
    """Rows rebuilt from recorded absolute targets (as the reference harness rebuilds them).

    ``first[f]`` moves from the observed pose at ``f`` to target ``f`` (a window's first row);
    ``chain[f]`` moves from target ``f-1`` to target ``f`` (every later row). Accumulating a
    window's rows from its observed start state therefore reproduces the recorded targets.
    """
    targets = cast("list[dict[str, ArmCommand]]", traj.targets)  # the callers checked it is set
    n = len(targets)
    first = np.zeros((n, spec.action_dim))
    chain = np.zeros((n, spec.action_dim))
    for i, arm in enumerate(spec.arms):
        sl = spec.arm_slice(i)
        for f in range(n):
            target = targets[f][arm.name]
            first[f, sl.start : sl.start + 6] = pose_delta(traj.states[f].arms[arm.name].ee_pose, target.pose)
            if f > 0:
                prev = targets[f - 1][arm.name].pose
                chain[f, sl.start : sl.start + 6] = pose_delta(prev, target.pose)
            first[f, sl.start + 6] = chain[f, sl.start + 6] = target.gripper
    return first, chain


def window_rows(traj: Trajectory, spec: EmbodimentSpec, start: int, horizon: int) -> FloatArray:
    """The ``horizon`` action rows of the window at ``start``, unrounded and never clipped."""
    if traj.targets is None:
        return np.asarray(traj.actions, dtype=float)[start : start + horizon]
    first, chain = _target_rows(traj, spec)
    return np.concatenate([first[start : start + 1], chain[start + 1 : start + horizon]])


def window_valid_mask(traj: Trajectory, spec: EmbodimentSpec, horizon: int) -> NDArray[np.bool_]:
    """Valid starts ``0..N−1−H``, judged on the rows each window would really carry."""
    if traj.targets is None:
        return valid_starts(traj.actions, spec, horizon)
    first, chain = _target_rows(traj, spec)
    chain_ok = valid_rows(chain, spec)
    chain_ok[0] = True  # row 0 never follows a target inside a window
    bad = np.concatenate([[0], np.cumsum(~chain_ok)])
    n_starts = len(first) - horizon + 1
    if n_starts <= 0:
        return np.zeros(0, dtype=bool)
    starts = np.arange(n_starts)
    inner_ok: NDArray[np.bool_] = (bad[starts + horizon] - bad[starts + 1]) == 0
    return valid_rows(first, spec)[:n_starts] & inner_ok


def _select(method: str, traj: Trajectory, spec: EmbodimentSpec, horizon: int, count: int) -> list[int]:
    valid = window_valid_mask(traj, spec, horizon)
    n = traj.num_frames
    if method == "uniform":
        return select_windows(n, horizon, count, valid)
    if method == "terminal_fallback":
        return select_windows_terminal_fallback(n, horizon, count, valid)
    if method == "gripper_events":
        acts = np.asarray(traj.actions, dtype=float)
        cols = [spec.arm_slice(i).start + 6 for i in range(len(spec.arms))]
        return select_windows_gripper_events(acts[:, cols], horizon, count, valid)
    raise ValueError(f"unknown window selection method {method!r}; use one of {', '.join(METHODS)}.")


def build_train_episode(
    traj: Trajectory,
    spec: EmbodimentSpec,
    horizon: int,
    count: int,
    method: str = "uniform",
    *,
    image_cache: ImageCache | None = None,
) -> TrainEpisode:
    """One demonstration's TRAIN records (see ``build_train_bundle``)."""
    traj.check(spec)
    cache = image_cache or ImageCache()
    where = f"demonstration {traj.source_id!r}"
    starts = _starts(method, traj, spec, horizon, count, where)
    eid = traj.episode_id
    observations: dict[int, TrainObservation] = {}

    def observation(f: int) -> TrainObservation:
        if f not in observations:
            image = cache.encode_jpegs({c.name: traj.frames[c.name][f] for c in spec.cameras}, spec)
            observations[f] = TrainObservation(f, traj.states[f].to_json(spec), image)
        return observations[f]

    terminal = traj.num_frames - 1
    records: list[TrainRecord] = []
    prev_end: int | None = None
    for k, s in enumerate(starts):
        e = s + horizon
        rows = np.round(window_rows(traj, spec, s, horizon), ROW_DECIMALS)
        _row_contract(rows, spec, where, s)
        if prev_end is not None and s > prev_end:
            records.append(TrajectoryGap("TRAIN", "unshown", prev_end, s, episode_id=eid))
        if prev_end != s:
            records.append(observation(s))
        receipt = _synthetic_receipt(spec, rows, traj.states[s], traj.states[e], s, horizon)
        block = TrainBlock(
            index=k,
            start=s,
            end=e,
            call_id=train_call_id(traj.source_id, k, s),
            rows=tuple(tuple(float(v) for v in row) for row in rows),
            receipt=receipt,
            start_observation=observation(s),
            result_observation=observation(e),
        )
        records.append(block)
        records.append(observation(e))
        prev_end = e
    assert prev_end is not None
    terminal_gap = prev_end < terminal
    if terminal_gap:
        records.append(TrajectoryGap("TRAIN", "unshown", prev_end, terminal, episode_id=eid))
        obs = observation(terminal)
        records.append(TrainObservation(obs.step, obs.state, obs.image, end_of_example=True))
    else:
        last = records[-1]
        assert isinstance(last, TrainObservation)
        records[-1] = TrainObservation(last.step, last.state, last.image, end_of_example=True)

    calibration = traj.calibration.get(spec.head_camera) if spec.head_camera else None
    return TrainEpisode(
        source_id=traj.source_id,
        episode_id=eid,
        num_frames=traj.num_frames,
        starts=tuple(starts),
        records=tuple(records),
        calibration=calibration,
        terminal_gap=terminal_gap,
        provenance=_provenance(traj, starts, terminal, terminal_gap),
    )


def _starts(method: str, traj: Trajectory, spec: EmbodimentSpec, horizon: int, count: int, where: str) -> list[int]:
    """The selected window starts; a failed selection names the demonstration and its numbers."""
    try:
        return _select(method, traj, spec, horizon, count)
    except WindowSelectionError as exc:
        raise WindowSelectionError(
            f"{where} (N={traj.num_frames}, H={horizon}, J={count}, bounds "
            f"{spec.max_translation_m} m / {spec.max_rotation_rad} rad per step): {exc}"
        ) from None


def _provenance(traj: Trajectory, starts: Sequence[int], terminal: int, terminal_gap: bool) -> dict[str, Any]:
    """Where a TRAIN episode came from and which windows it kept."""
    return {
        "source_id": traj.source_id,
        "episode_id": traj.episode_id,
        "task": traj.task,
        "embodiment": traj.embodiment,
        "layout": traj.layout,
        "seed": traj.seed,
        "success": traj.success,
        "num_frames": traj.num_frames,
        "selected_starts": list(starts),
        "terminal_frame": terminal,
        "terminal_gap": terminal_gap,
    }


def build_train_bundle(
    trajectories: Sequence[Trajectory],
    spec: EmbodimentSpec,
    horizon: int,
    count: int,
    method: str = "uniform",
    *,
    image_cache: ImageCache | None = None,
) -> TrainBundle:
    """K demonstrations × J windows as TRAIN records for the fixed request prefix.

    ``spec`` must already carry the task's bound overrides (``spec.for_task``): validity and
    the LIVE contract are checked against it. ``method`` is ``uniform`` (the paper's main rule),
    ``terminal_fallback`` or ``gripper_events``.
    """
    if method not in METHODS:
        raise ValueError(f"unknown window selection method {method!r}; use one of {', '.join(METHODS)}.")
    if not trajectories:
        raise ValueError("a TRAIN bundle needs at least one demonstration (shots >= 1).")
    ids = [t.source_id for t in trajectories]
    if len(set(ids)) != len(ids):
        raise ValueError(f"demonstrations must come from distinct sources; got {ids}.")
    tasks = {t.task for t in trajectories}
    if len(tasks) != 1:
        raise ValueError(f"all demonstrations of one bundle must share a task; got {sorted(tasks)}.")
    for t in trajectories:
        if t.embodiment != spec.name:
            raise ValueError(
                f"demonstration {t.source_id!r} was recorded on {t.embodiment!r}, not {spec.name!r}."
            )
    cache = image_cache or ImageCache()
    episodes = tuple(
        build_train_episode(t, spec, horizon, count, method, image_cache=cache) for t in trajectories
    )
    provenance = {
        "method": method,
        "horizon": horizon,
        "count": count,
        "max_translation_m": spec.max_translation_m,
        "max_rotation_rad": spec.max_rotation_rad,
        "episodes": [e.provenance for e in episodes],
    }
    return TrainBundle(
        embodiment=spec.name,
        task=trajectories[0].task,
        horizon=horizon,
        count=count,
        method=method,
        episodes=episodes,
        provenance=provenance,
    )


__all__ = [
    "METHODS",
    "TrainBlock",
    "TrainBundle",
    "TrainEpisode",
    "TrainObservation",
    "Trajectory",
    "build_train_bundle",
    "build_train_episode",
    "train_call_id",
    "window_rows",
    "window_valid_mask",
]
