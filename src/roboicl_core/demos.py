"""Demonstration context (TRAIN): window selection, synthetic receipts and the TRAIN bundle.

From each recorded trajectory we keep J non-overlapping windows of H recorded action rows. Each
window becomes one TRAIN interaction in the shared grammar: start observation, the recorded rows as
an ``act`` call, a synthetic receipt (marked ``source: TRAIN``, with the recorded result state),
and the result observation. Omitted stretches are explicit ``<TRAJECTORY_GAP>`` records.

Window rules (the paper's appendix "Selecting main demonstration windows"):

* ``select_windows``: ℓ = N−1−H is the final start; targets ``round(i·ℓ/(J−1))`` (ties to
  even); windows 0 and ℓ must be valid; interior starts are chosen greedily in temporal order as
  the valid start nearest the target inside ``[s_{i−1}+H, ℓ−H(J−1−i)]``, ties to the earlier
  frame. (The public reference code uses a global DP instead; the two differ on sparse masks.)
* ``select_windows_terminal_fallback``: the same rule with ℓ replaced by the latest valid start at
  or before N−1−H; the true terminal observation is then kept separately behind a gap.
* ``select_windows_gripper_events``: for the K=3, J=5 shot-scaling study (see its docstring).

A start is valid when every row of its window is inside the per-step translation and rotation
norm bounds for every arm. Source rows are never clipped or rewritten, only rounded to 6 decimals.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from .geometry import accumulate_pose, pose_delta
from .grammar import act_arguments, command_json, ledger_sha256, tracking_json
from .images import EncodedImage, ImageCache
from .types import (
    WINDOW_METHODS,
    ArmCommand,
    CameraCalibration,
    EmbodimentSpec,
    ExecutionReceipt,
    RobotState,
    TrajectoryGap,
)

#: Tolerance on the norm bounds, as the LIVE validator uses.
BOUND_TOLERANCE = 1e-6
ROW_DECIMALS = 6

METHODS = WINDOW_METHODS


class WindowSelectionError(ValueError):
    """No valid set of demonstration windows exists for the given numbers."""


# --------------------------------------------------------------------------------------------------
# Recorded trajectories
# --------------------------------------------------------------------------------------------------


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
    actions: np.ndarray
    targets: list[dict[str, ArmCommand]] | None = None
    """Absolute commanded targets (N−1), when the recorder kept them; provenance only."""
    frames: dict[str, list[bytes]] = field(default_factory=dict)
    calibration: dict[str, CameraCalibration] = field(default_factory=dict)
    layout: int = 0
    seed: int = 0
    success: bool = True
    meta: dict[str, Any] = field(default_factory=dict)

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
            raise ValueError(f"{where} has {n} observation(s); a demonstration needs at least 2.")
        if acts.shape != (n - 1, spec.action_dim):
            raise ValueError(
                f"{where}: actions have shape {acts.shape}, expected ({n - 1}, {spec.action_dim}) "
                f"(N-1 rows of d_a numbers for N={n} observations of {spec.name!r})."
            )
        for cam in spec.cameras:
            got = len(self.frames.get(cam.name, ()))
            if got != n:
                raise ValueError(
                    f"{where}: camera {cam.name!r} has {got} frames, expected {n} (one per observation); "
                    f"re-record the demonstration with every camera of {spec.name!r}."
                )
        if self.targets is not None and len(self.targets) != n - 1:
            raise ValueError(f"{where}: {len(self.targets)} targets for {n - 1} action rows.")


def source_episode_id(source_id: str) -> str:
    return hashlib.sha256(source_id.encode("utf-8")).hexdigest()[:16]


def train_call_id(source_id: str, index: int, start: int) -> str:
    """``train_<sha256(source_id)[:16]>_<k>_<start>``."""
    return f"train_{source_episode_id(source_id)}_{int(index)}_{int(start)}"


# --------------------------------------------------------------------------------------------------
# Window validity and selection
# --------------------------------------------------------------------------------------------------


def valid_rows(actions: np.ndarray, spec: EmbodimentSpec) -> np.ndarray:
    """Per row: every arm's translation and rotation-vector norms are inside the step bounds."""
    acts = np.asarray(actions, dtype=float)
    if acts.ndim != 2 or acts.shape[1] != spec.action_dim:
        raise ValueError(f"actions must be (rows, {spec.action_dim}), got {acts.shape}")
    ok = np.ones(len(acts), dtype=bool)
    for i in range(len(spec.arms)):
        block = acts[:, spec.arm_slice(i)]
        t = np.linalg.norm(block[:, 0:3], axis=1)
        r = np.linalg.norm(block[:, 3:6], axis=1)
        # NaN norms compare False, so non-finite rows are invalid.
        ok &= (t <= spec.max_translation_m + BOUND_TOLERANCE) & (r <= spec.max_rotation_rad + BOUND_TOLERANCE)
    return ok


def valid_starts(actions: np.ndarray, spec: EmbodimentSpec, horizon: int) -> np.ndarray:
    """Boolean mask over starts ``0..N−1−H``: every row of window ``[s, s+H)`` is within bounds."""
    ok = valid_rows(actions, spec)
    n_rows = len(ok)
    if horizon < 1 or n_rows < horizon:
        return np.zeros(max(0, n_rows - horizon + 1), dtype=bool)
    bad = np.concatenate([[0], np.cumsum(~ok)])
    return (bad[horizon:] - bad[:-horizon]) == 0


def _check_mask(valid: Sequence[bool] | np.ndarray | None, last: int) -> np.ndarray:
    if valid is None:
        return np.ones(last + 1, dtype=bool)
    mask = np.asarray(valid, dtype=bool)
    if mask.shape != (last + 1,):
        raise ValueError(
            f"validity mask has {mask.size} entries; it needs one per start 0..{last} ({last + 1})"
        )
    return mask


def _require_span(num_frames: int, horizon: int, count: int, what: str = "") -> int:
    if horizon < 1:
        raise WindowSelectionError(f"horizon H={horizon} is not valid; it must be >= 1.")
    if count < 2:
        raise WindowSelectionError(
            f"J={count} windows: selection keeps both trajectory endpoints, so J must be >= 2 "
            f"(set blocks_per_demo >= 2)."
        )
    last = num_frames - 1 - horizon
    if last < (count - 1) * horizon:
        raise WindowSelectionError(
            f"{what}N={num_frames} observations hold at most {max(0, last // horizon + 1)} "
            f"non-overlapping windows of H={horizon} ending at frame N-1, fewer than J={count}; "
            f"lower blocks_per_demo (J) or the horizon, or record a longer demonstration."
        )
    return last


def uniform_targets(last: int, count: int) -> list[int]:
    """``round(i·ℓ/(J−1))`` for i = 0..J−1, exact rational rounding with ties to even."""
    return [round(Fraction(i * last, count - 1)) for i in range(count)]


def _nearest_valid(mask: np.ndarray, lo: int, hi: int, target: int) -> int | None:
    """The valid start in ``[lo, hi]`` nearest ``target``; distance ties go to the earlier frame."""
    if lo > hi:
        return None
    idx = np.flatnonzero(mask[lo : hi + 1]) + lo
    if idx.size == 0:
        return None
    dist = np.abs(idx - target)
    # argmin returns the first minimum, i.e. the earlier frame on a tie.
    return int(idx[int(np.argmin(dist))])


def _greedy(mask: np.ndarray, last: int, horizon: int, targets: Sequence[int], what: str) -> list[int]:
    count = len(targets)
    if not mask[0]:
        raise WindowSelectionError(
            f"{what}the first window [0, {horizon}) is not valid (a row exceeds the step bounds); "
            f"the first window must be valid. Trim the demonstration's start or re-record it."
        )
    if not mask[last]:
        raise WindowSelectionError(
            f"{what}the last window [{last}, {last + horizon}) ending at the terminal frame is not valid; "
            f"use the terminal-fallback selection (task.terminal_fallback) or re-record the demonstration."
        )
    starts = [0]
    for i in range(1, count - 1):
        lo = starts[-1] + horizon
        hi = last - horizon * (count - 1 - i)
        s = _nearest_valid(mask, lo, hi, targets[i])
        if s is None:
            raise WindowSelectionError(
                f"{what}window {i} of J={count} (H={horizon}, final start {last}) needs a valid start "
                f"in [{lo}, {hi}] near target {targets[i]}, and none of those starts is valid; "
                f"lower blocks_per_demo (J) or re-record a demonstration within the step bounds."
            )
        starts.append(s)
    starts.append(last)
    return starts


def select_windows(
    num_frames: int, horizon: int, count: int = 12, valid: Sequence[bool] | np.ndarray | None = None
) -> list[int]:
    """The paper's main rule: J starts from 0 to N−1−H near uniform targets (see module docstring).

    ``valid`` has one entry per start ``0..N−1−H`` (``valid_starts``); ``None`` means all valid.
    """
    last = _require_span(num_frames, horizon, count)
    mask = _check_mask(valid, last)
    return _greedy(mask, last, horizon, uniform_targets(last, count), "")


def select_windows_terminal_fallback(
    num_frames: int, horizon: int, count: int = 12, valid: Sequence[bool] | np.ndarray | None = None
) -> list[int]:
    """The main rule with the final start moved to the latest valid start at or before N−1−H.

    Targets are placed relative to that start. When it is earlier than N−1−H the last window ends
    before the terminal frame, and the bundle keeps the terminal observation behind a gap.
    """
    last = _require_span(num_frames, horizon, count)
    mask = _check_mask(valid, last)
    candidates = np.flatnonzero(mask)
    if candidates.size == 0:
        raise WindowSelectionError(
            f"no start in 0..{last} is valid (N={num_frames}, H={horizon}); every window has a row "
            f"outside the step bounds. Re-record the demonstration within the bounds."
        )
    final = int(candidates[-1])
    if final < (count - 1) * horizon:
        raise WindowSelectionError(
            f"terminal fallback: the latest valid start is {final}, too early for J={count} "
            f"non-overlapping windows of H={horizon} (needs >= {(count - 1) * horizon}); lower "
            f"blocks_per_demo (J) or re-record the demonstration."
        )
    return _greedy(mask[: final + 1], final, horizon, uniform_targets(final, count), "terminal fallback: ")


def gripper_events(grippers: np.ndarray, threshold: float = 0.5) -> list[int]:
    """Rows where any arm's gripper command crosses ``threshold`` (open ↔ closed).

    Binarising at the threshold treats a scripted 1→0 step and a teleoperated ramp alike.
    """
    g = np.asarray(grippers, dtype=float)
    if g.ndim == 1:
        g = g[:, None]
    closed = g < threshold
    change = np.any(closed[1:] != closed[:-1], axis=1)
    return [int(f) + 1 for f in np.flatnonzero(change)]


def select_windows_gripper_events(
    grippers: np.ndarray,
    horizon: int,
    count: int = 5,
    valid: Sequence[bool] | np.ndarray | None = None,
    *,
    threshold: float = 0.5,
) -> list[int]:
    """Windows centred on gripper command changes, then aligned to the trajectory endpoints.

    What we chose (the paper names the heuristic only):

    1. events are rows where some arm's gripper command crosses ``threshold``; events closer
       than H to an earlier kept event are merged into it;
    2. endpoint alignment: window 0 starts at frame 0 and window J−1 at N−1−H, as in the main
       rule, so the first and terminal observations are always shown;
    3. the J−2 interior windows target ``event − H//2`` (the change sits mid-window, so the start
       observation shows the approach and the result shows the outcome). With more events than
       slots, events are subsampled evenly (first and last kept); with fewer, the remaining slots
       take the uniform targets farthest from any event target;
    4. targets are then resolved to valid, non-overlapping starts exactly as the main rule does
       (greedy in temporal order, nearest valid start inside the feasibility interval).

    ``grippers`` is ``(N−1, arms)``: the gripper column of each arm's action block.
    """
    g = np.asarray(grippers, dtype=float)
    num_frames = len(g) + 1
    last = _require_span(num_frames, horizon, count)
    mask = _check_mask(valid, last)
    slots = count - 2
    events: list[int] = []
    for e in gripper_events(g, threshold):
        if not events or e - events[-1] >= horizon:
            events.append(e)
    centred = sorted({min(max(e - horizon // 2, 0), last) for e in events})
    if len(centred) > slots:
        if slots == 1:
            centred = [centred[len(centred) // 2]]
        elif slots > 1:
            n = len(centred)
            centred = [centred[round(Fraction(k * (n - 1), slots - 1))] for k in range(slots)]
        else:
            centred = []
    interior = list(centred)
    uniform = uniform_targets(last, count)[1:-1]
    while len(interior) < slots:
        pool = [u for u in uniform if u not in interior]
        far = max(pool, key=lambda u: (min((abs(u - t) for t in interior), default=math.inf), -u))
        interior.append(far)
    targets = [0, *sorted(interior), last]
    return _greedy(mask, last, horizon, targets, "gripper events: ")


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


def _row_contract(rows: np.ndarray, spec: EmbodimentSpec, where: str, start: int) -> None:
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
    spec: EmbodimentSpec, rows: np.ndarray, start_state: RobotState, result_state: RobotState,
    start: int, horizon: int,
) -> dict[str, Any]:
    poses = {arm.name: np.asarray(start_state.arms[arm.name].ee_pose, dtype=float) for arm in spec.arms}
    ledger = []
    commands: dict[str, ArmCommand] = {}
    for i, row in enumerate(rows):
        commands = {}
        for a, arm in enumerate(spec.arms):
            block = row[spec.arm_slice(a)]
            poses[arm.name] = accumulate_pose(poses[arm.name], block[:6])
            commands[arm.name] = ArmCommand(poses[arm.name], float(block[6]))
        ledger.append({"step": start + i + 1, "command": command_json(spec, commands)})
    receipt = ExecutionReceipt(
        start_step=start,
        end_step=start + horizon,
        predicted_steps=horizon,
        dispatched_steps=horizon,
        executed_steps=horizon,
        ledger_sha256=ledger_sha256(ledger),
        last_submitted_command=ledger[-1]["command"],
        latest_tracking=tracking_json(spec, commands, result_state),
        controller_events=None,
        sampled_steps=[start, start + horizon],
        terminal=None,
        source="TRAIN",
        result_state=result_state.to_json(spec),
    )
    return receipt.to_json()


def _target_rows(traj: Trajectory, spec: EmbodimentSpec) -> tuple[np.ndarray, np.ndarray]:
    """Rows rebuilt from recorded absolute targets (as the reference harness rebuilds them).

    ``first[f]`` moves from the observed pose at ``f`` to target ``f`` (a window's first row);
    ``chain[f]`` moves from target ``f-1`` to target ``f`` (every later row). Accumulating a
    window's rows from its observed start state therefore reproduces the recorded targets.
    """
    n = len(traj.targets)
    first = np.zeros((n, spec.action_dim))
    chain = np.zeros((n, spec.action_dim))
    for i, arm in enumerate(spec.arms):
        sl = spec.arm_slice(i)
        for f in range(n):
            target = traj.targets[f][arm.name]
            first[f, sl.start : sl.start + 6] = pose_delta(traj.states[f].arms[arm.name].ee_pose, target.pose)
            if f > 0:
                prev = traj.targets[f - 1][arm.name].pose
                chain[f, sl.start : sl.start + 6] = pose_delta(prev, target.pose)
            first[f, sl.start + 6] = chain[f, sl.start + 6] = target.gripper
    return first, chain


def window_rows(traj: Trajectory, spec: EmbodimentSpec, start: int, horizon: int) -> np.ndarray:
    """The ``horizon`` action rows of the window at ``start``, unrounded and never clipped."""
    if traj.targets is None:
        return np.asarray(traj.actions, dtype=float)[start : start + horizon]
    first, chain = _target_rows(traj, spec)
    return np.concatenate([first[start : start + 1], chain[start + 1 : start + horizon]])


def window_valid_mask(traj: Trajectory, spec: EmbodimentSpec, horizon: int) -> np.ndarray:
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
    inner_ok = (bad[starts + horizon] - bad[starts + 1]) == 0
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
    try:
        starts = _select(method, traj, spec, horizon, count)
    except WindowSelectionError as exc:
        raise WindowSelectionError(
            f"{where} (N={traj.num_frames}, H={horizon}, J={count}, bounds "
            f"{spec.max_translation_m} m / {spec.max_rotation_rad} rad per step): {exc}"
        ) from None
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
    provenance = {
        "source_id": traj.source_id,
        "episode_id": eid,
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
    return TrainEpisode(
        source_id=traj.source_id,
        episode_id=eid,
        num_frames=traj.num_frames,
        starts=tuple(starts),
        records=tuple(records),
        calibration=calibration,
        terminal_gap=terminal_gap,
        provenance=provenance,
    )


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

    ``spec`` must already carry the task's bound overrides (``spec.with_bounds``): validity and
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
    "WindowSelectionError",
    "build_train_bundle",
    "build_train_episode",
    "gripper_events",
    "select_windows",
    "select_windows_gripper_events",
    "select_windows_terminal_fallback",
    "train_call_id",
    "uniform_targets",
    "valid_rows",
    "window_rows",
    "window_valid_mask",
    "valid_starts",
]
