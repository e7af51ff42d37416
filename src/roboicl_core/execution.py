"""The deterministic execution layer: validated chunk -> executed prefix -> receipt.

The model's raw ``act`` arguments become an ``ActionChunk`` (or a zero-step refusal) in
``validation.parse_act``, before they reach this layer.

``Executor.execute`` runs a chunk one control step at a time:

    accumulate world-frame targets -> IK (seeded from the last accepted target) -> continuity guard
    -> embodiment.apply -> observe -> tracking residual -> tracking guard -> episode end check

and stops at the first row it cannot execute safely. Rows before that row have run; that row and the
rest are discarded, and the receipt says so. It talks to the robot only through the ``Embodiment``
contract. An embodiment may expose ``periodic_joints: Mapping[arm, Sequence[bool]]`` to mark joints
without limits, whose differences the continuity guard wraps at 2π.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from .contracts import ActContext, PeriodicJoints
from .geometry import accumulate_pose, wrap_angle
from .grammar import (  # one implementation for TRAIN and LIVE
    HOLD_ARM_TARGETS,
    HOLD_GRIPPER_TARGETS,
    execution_receipt,
    tracking_json,
)
from .types import (
    ActionChunk,
    ArmCommand,
    ArmSpec,
    ControllerEvent,
    EmbodimentSpec,
    ExecutionReceipt,
    FloatArray,
    IKResult,
    Observation,
    RobotState,
)

#: Consecutive over-limit tracking residuals that interrupt a chunk.
TRACKING_CONSECUTIVE = 2
#: Bisection steps for a refused row's largest admissible scale (1/128 resolution, ~8 IK solves).
ADMISSIBLE_SCALE_BISECTIONS = 7

TRACKING_REASON = "Two consecutive large arm target residuals; reobserve and replan."


# --------------------------------------------------------------------------------------------------
# Receipt helpers
# --------------------------------------------------------------------------------------------------


def tracking_residual(
    spec: EmbodimentSpec,
    commands: Mapping[str, ArmCommand],
    state: RobotState,
    joint_targets: Mapping[str, FloatArray] | None = None,
) -> dict[str, dict[str, float]]:
    """Per arm: distance and rotation angle between the commanded and the observed EE pose.

    The grammar's ``tracking_json`` (one residual for TRAIN and LIVE receipts); with
    ``joint_targets`` each arm also gets ``max_joint_error_rad`` (used for joint-space commands such
    as the safety hold).
    """
    out = tracking_json(spec, commands, state)
    if joint_targets is not None:
        for arm in spec.arms:
            err = np.asarray(joint_targets[arm.name], float) - np.asarray(state.arms[arm.name].joints, float)
            out[arm.name]["max_joint_error_rad"] = _r6(np.max(np.abs(err))) if err.size else 0.0
    return out


def _joint_delta(a: FloatArray, b: FloatArray, periodic: NDArray[np.bool_] | None) -> FloatArray:
    d: FloatArray = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if periodic is not None and periodic.any():
        d = np.where(periodic, wrap_angle(d), d)
    return d


def _r6(x: float) -> float:
    return round(float(x), 6)


def refusal_summary(receipt: Mapping[str, Any]) -> str:
    """Why one zero-step receipt refused its call, in a short phrase (for the safety-hold line)."""
    if receipt.get("error"):
        return f"{receipt['error']}: {str(receipt.get('detail', ''))[:120]}"
    for event in receipt.get("controller_events") or []:
        kind = str(event.get("type", "refused"))
        row = event.get("action_index")
        where = f" at row {row}" if row is not None else ""
        parts = []
        for v in event.get("violations") or []:
            error = v.get("error", "")
            if error == "joint_target_jump":
                parts.append(f"{v.get('arm')} {v.get('joint')} would jump {v.get('max_current_delta_rad')} rad "
                             f"(largest admissible scale {v.get('largest_admissible_scale')})")
            elif error == "target_outside_workspace":
                parts.append(f"{v.get('arm')} target {v.get('target_position_m')} outside the workspace "
                             f"(nearest {v.get('nearest_admissible_position_m')})")
            elif error == "target_unreachable":
                parts.append(f"{v.get('arm')} target out of reach by {v.get('position_error_m')} m")
            else:
                parts.append(f"{v.get('arm')} {error}")
        if event.get("reason"):
            parts.append(str(event["reason"])[:120])
        return f"{kind}{where}" + (f" ({'; '.join(parts)})" if parts else "")
    return "no motion"


# --------------------------------------------------------------------------------------------------
# Execution
# --------------------------------------------------------------------------------------------------


@dataclass
class StepRecord:
    """One executed control step."""

    step: int
    """The step the robot reached (start + 1 for the first row)."""
    commands: dict[str, ArmCommand]
    joint_targets: dict[str, FloatArray]
    tracking: dict[str, dict[str, float]]


@dataclass
class ExecutionResult:
    """What executing a chunk did: the receipt the model reads plus what the loop needs."""

    receipt: ExecutionReceipt
    observation: Observation
    """State after the last executed step, unrendered; ``step = start + executed``."""
    steps: list[StepRecord] = field(default_factory=list)
    interrupted: bool = False
    """The tracking guard stopped the chunk with commands left."""
    rejected: bool = False
    """A row was rejected (IK continuity, IK failure, workspace) or the chunk was vetoed."""
    terminal: bool = False
    """``should_stop`` ended the chunk (the episode is over)."""

    @property
    def executed_steps(self) -> int:
        return len(self.steps)


class Executor:
    """Runs validated chunks on one embodiment with the continuity and tracking guards."""

    def __init__(
        self,
        embodiment: Any,
        spec: EmbodimentSpec,
        horizon: int,
        *,
        tracking_guard: bool = True,
        tracking_position_m: float = 0.05,
        tracking_orientation_rad: float = 0.5,
        tracking_joint_rad: float = 0.5,
        before_act: Callable[[ActionChunk, ActContext], str | None] | None = None,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}")
        self.embodiment = embodiment
        self.spec = spec
        self.horizon = int(horizon)
        self.tracking_guard = bool(tracking_guard)
        self.tracking_position_m = float(tracking_position_m)
        self.tracking_orientation_rad = float(tracking_orientation_rad)
        self.tracking_joint_rad = float(tracking_joint_rad)
        self.before_act = before_act
        self._last_step: StepRecord | None = None
        """The last step this executor ran: what a safety hold from the state it reached repeats."""
        declared = (embodiment.periodic_joints or {}) if isinstance(embodiment, PeriodicJoints) else {}
        self._periodic: dict[str, NDArray[np.bool_] | None] = {}
        for arm in spec.arms:
            mask: Sequence[bool] | NDArray[np.bool_] | None = declared.get(arm.name)
            if mask is not None:
                mask = np.asarray(mask, dtype=bool).reshape(-1)
                if mask.shape != (arm.dof,):
                    raise ValueError(
                        f"periodic_joints[{arm.name!r}] has {mask.size} flags; arm {arm.name!r} "
                        f"has {arm.dof} joints {arm.joint_names}"
                    )
            self._periodic[arm.name] = mask

    # ---------------------------------------------------------------------------------------------

    def execute(
        self,
        chunk: ActionChunk,
        observation: Observation,
        *,
        max_steps: int | None = None,
        should_stop: Callable[[int], bool] | None = None,
    ) -> ExecutionResult:
        """Execute the admissible prefix of ``chunk`` from ``observation`` (the latest observed state).

        ``max_steps`` caps the dispatched rows (steps left in the episode); ``should_stop(step)`` is
        called after every executed step and ends the chunk when it returns True.
        """
        spec = self.spec
        start = int(observation.step)
        rows = self._rows(chunk)
        predicted = int(rows.shape[0])
        dispatched = min(predicted, self.horizon)
        if max_steps is not None:
            dispatched = max(0, min(dispatched, int(max_steps)))
        idle = replace(observation, images={})

        veto = self._veto(chunk, observation, dispatched)
        if veto is not None:
            return self._result(start, predicted, 0, [], [veto], idle, rejected=True)

        poses = {a.name: np.asarray(observation.state.arms[a.name].ee_pose, float) for a in spec.arms}
        previous: dict[str, FloatArray] | None = None  # last accepted joint targets
        steps: list[StepRecord] = []
        events: list[ControllerEvent] = []
        last_obs = idle
        over_in_a_row = 0
        rejected = interrupted = terminal = False

        for k in range(dispatched):
            commands, grippers, next_poses, bad_targets = self._row_commands(rows[k], poses)
            refusal = None
            if bad_targets:
                refusal = self._rejection("action_rejected_ik_continuity", k, dispatched, bad_targets)
            elif outside := self._workspace_violations(commands):
                refusal = self._rejection("action_rejected_workspace", k, dispatched, outside)
            else:
                joint_targets, refusal = self._joint_targets(k, dispatched, rows[k], poses, commands, previous)
            if refusal is not None:
                events.append(refusal)
                rejected = True
                break

            self.embodiment.apply(joint_targets, grippers)
            previous = joint_targets
            poses = next_poses
            reached = start + k + 1
            last_obs = replace(self.embodiment.observe(render=False), step=reached)
            tracking = tracking_residual(spec, commands, last_obs.state)
            steps.append(StepRecord(reached, commands, joint_targets, tracking))
            self._last_step = steps[-1]

            over_in_a_row = over_in_a_row + 1 if self._over_limits(tracking, joint_targets, last_obs) else 0
            if should_stop is not None and should_stop(reached):
                terminal = True
            remaining = dispatched - (k + 1)
            if self.tracking_guard and over_in_a_row >= TRACKING_CONSECUTIVE and remaining > 0:
                events.append(ControllerEvent("chunk_interrupted_tracking_error", discarded_commands=remaining,
                                              reason=TRACKING_REASON))
                interrupted = True
            if terminal or interrupted:
                break

        return self._result(
            start, predicted, dispatched, steps, events, last_obs,
            rejected=rejected, interrupted=interrupted, terminal=terminal,
        )

    def _rows(self, chunk: ActionChunk) -> FloatArray:
        rows = np.asarray(chunk.rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != self.spec.action_dim:
            raise ValueError(f"chunk rows have shape {rows.shape}; the executor needs (n, {self.spec.action_dim}) "
                             "rows from parse_act")
        return rows

    def _veto(self, chunk: ActionChunk, observation: Observation, dispatched: int) -> ControllerEvent | None:
        """The ``action_vetoed`` event when a ``roboicl_before_act`` plugin refuses the chunk."""
        if self.before_act is None:
            return None
        context = ActContext(step=int(observation.step), spec=self.spec, state=observation.state,
                             observation=observation, dispatched_steps=dispatched)
        reason = self.before_act(chunk, context)
        if reason is None:
            return None
        text = str(reason).strip() or "vetoed by a safety plugin that gave no reason"
        return ControllerEvent("action_vetoed", rejected_action_executed=False, reason=text)

    def _row_commands(self, row: FloatArray, poses: Mapping[str, FloatArray]
                      ) -> tuple[dict[str, ArmCommand], dict[str, float], dict[str, FloatArray], list[dict[str, Any]]]:
        """One row's per-arm commands, gripper targets and accumulated poses, or the arms whose target is invalid."""
        commands: dict[str, ArmCommand] = {}
        grippers: dict[str, float] = {}
        bad_targets: list[dict[str, Any]] = []
        next_poses: dict[str, FloatArray] = {}
        for a, arm in enumerate(self.spec.arms):
            block = row[self.spec.arm_slice(a)]
            try:
                pose = accumulate_pose(poses[arm.name], block[:6])
            except ValueError as exc:
                bad_targets.append({"arm": arm.name, "error": "invalid_candidate", "detail": str(exc)})
                continue
            next_poses[arm.name] = pose
            # The command (ledger, IK target) is the float32 target, as the reference dispatches it.
            commands[arm.name] = ArmCommand(
                pose=np.asarray(pose, dtype=np.float32).astype(float), gripper=float(block[6])
            )
            grippers[arm.name] = float(block[6])
        return commands, grippers, next_poses, bad_targets

    def _joint_targets(self, k: int, dispatched: int, row: FloatArray, poses: Mapping[str, FloatArray],
                       commands: Mapping[str, ArmCommand], previous: dict[str, FloatArray] | None
                       ) -> tuple[dict[str, FloatArray], ControllerEvent | None]:
        """IK for the row's commands (seeded from the last accepted targets) through the continuity guard.

        Returns the joint targets, or the refusal event of row ``k`` (a joint jump names its largest
        admissible scale of the row).
        """
        spec = self.spec
        observed = {n: np.asarray(q, float).reshape(-1) for n, q in self.embodiment.joint_state().items()}
        seed = previous if previous is not None else observed
        results = self.embodiment.solve_ik({n: c.pose for n, c in commands.items()}, seed)
        joint_targets, violations = self._check_ik(results, observed, seed)
        if not violations:
            return joint_targets, None
        for v in violations:
            if v["error"] == "joint_target_jump":
                a = spec.arm_names.index(v["arm"])
                v["largest_admissible_scale"] = self._admissible_scale(
                    v["arm"], poses[v["arm"]], row[spec.arm_slice(a)][:6], observed, seed)
        unreachable = any(v["error"] == "target_unreachable" for v in violations)
        kind = "action_rejected_unreachable" if unreachable else "action_rejected_ik_continuity"
        return joint_targets, self._rejection(kind, k, dispatched, violations)

    def safety_hold(
        self,
        observation: Observation,
        *,
        reason: str = "",
        should_stop: Callable[[int], bool] | None = None,
    ) -> ExecutionResult:
        """One step repeating the last executed step's joint targets and the last commanded grippers; no IK, no guards.

        Where this executor's last step reached ``observation``'s step, the arm is still on its way
        to (or at) that step's targets: repeating them lets it come to rest there. Commanding the
        joints it happens to be at instead chases a moving arm (each hold starts from where the
        previous one let it drift: 7.5, 11.5, 14.2 mm over three holds after a Franka chunk at the
        per-step bound, against 7.5 mm once with the last targets). Before any step of this
        executor, or after someone else moved the robot, the observed joints are held.
        """
        spec = self.spec
        start = int(observation.step)
        last = self._last_step if self._last_step is not None and self._last_step.step == start else None
        grippers = {a.name: float(observation.state.arms[a.name].gripper) for a in spec.arms}
        if last is not None:
            joint_targets = {a.name: np.asarray(last.joint_targets[a.name], float).copy() for a in spec.arms}
            poses = {a.name: last.commands[a.name].pose for a in spec.arms}
        else:
            observed = {n: np.asarray(q, float).reshape(-1) for n, q in self.embodiment.joint_state().items()}
            joint_targets = {a.name: observed[a.name].copy() for a in spec.arms}
            poses = {a.name: np.asarray(observation.state.arms[a.name].ee_pose, dtype=np.float32).astype(float)
                     for a in spec.arms}
        commands = {a.name: ArmCommand(pose=poses[a.name], gripper=grippers[a.name]) for a in spec.arms}
        self.embodiment.apply(joint_targets, grippers)
        reached = start + 1
        obs = replace(self.embodiment.observe(render=False), step=reached)
        tracking = tracking_residual(spec, commands, obs.state, joint_targets)
        event = ControllerEvent("local_safety_hold", executed=True, arm_targets=HOLD_ARM_TARGETS,
                                gripper_targets=HOLD_GRIPPER_TARGETS, reason=reason or None)
        terminal = bool(should_stop(reached)) if should_stop is not None else False
        self._last_step = StepRecord(reached, commands, joint_targets, tracking)
        return self._result(start, 1, 1, [self._last_step], [event], obs, terminal=terminal)

    # ---------------------------------------------------------------------------------------------

    def _check_ik(
        self,
        results: Mapping[str, IKResult],
        observed: Mapping[str, FloatArray],
        seed: Mapping[str, FloatArray],
    ) -> tuple[dict[str, FloatArray], list[dict[str, Any]]]:
        targets: dict[str, FloatArray] = {}
        violations: list[dict[str, Any]] = []
        for arm in self.spec.arms:
            res = results.get(arm.name) if isinstance(results, Mapping) else None
            q, violation = self._arm_target(arm, res, observed[arm.name], seed[arm.name])
            if violation is None:
                targets[arm.name] = cast(FloatArray, q)  # _arm_target gives a q whenever no violation
            else:
                violations.append(violation)
        return targets, violations

    def _arm_target(self, arm: ArmSpec, res: Any, observed: FloatArray,
                    seed: FloatArray) -> tuple[FloatArray | None, dict[str, Any] | None]:
        """One arm's IK result as ``(joint targets, None)``, or ``(None, the violation)``."""
        limit = float(self.spec.max_joint_step_rad)
        q = None if res is None else np.asarray(getattr(res, "q", None), dtype=float).reshape(-1)
        if q is None or q.shape != (arm.dof,) or not all(map(math.isfinite, q.tolist())):
            return None, {
                "arm": arm.name,
                "error": "invalid_candidate",
                "detail": f"IK returned no finite {arm.dof}-joint solution",
            }
        if not getattr(res, "success", False):
            # The solver iterates to its tolerance, so a miss means the pose is out of reach.
            entry = {
                "arm": arm.name,
                "error": "target_unreachable",
                "position_error_m": _r6(res.position_error_m),
                "rotation_error_rad": _r6(res.rotation_error_rad),
            }
            reached = getattr(res, "reached_pose", None)
            if reached is not None and np.all(np.isfinite(reached)):
                entry["nearest_reachable_position_m"] = [_r6(v) for v in np.asarray(reached)[:3]]
            return None, entry
        periodic = self._periodic.get(arm.name)
        d_obs = np.abs(_joint_delta(q, observed, periodic))
        d_prev = np.abs(_joint_delta(q, seed, periodic))
        worst = np.maximum(d_obs, d_prev)
        if float(worst.max()) > limit:
            return None, {
                "arm": arm.name,
                "joint": arm.joint_names[int(np.argmax(worst))],
                "error": "joint_target_jump",
                "max_current_delta_rad": _r6(d_obs.max()),
                "max_previous_delta_rad": _r6(d_prev.max()),
                "limit_rad": limit,
            }
        return q, None

    def _admissible_scale(self, arm_name: str, pose: FloatArray, increment: FloatArray,
                          observed: Mapping[str, FloatArray], seed: Mapping[str, FloatArray]) -> float:
        """The largest factor (two decimals, rounded down) by which the refused row's increment
        passes IK and the continuity guard from the same state; 0 when even holding still fails
        (the arm lags its previous target by more than the limit)."""
        arm = next(a for a in self.spec.arms if a.name == arm_name)

        def passes(scale: float) -> bool:
            try:
                target = accumulate_pose(pose, scale * np.asarray(increment, float))
            except ValueError:
                return False
            target = np.asarray(target, dtype=np.float32).astype(float)
            res = self.embodiment.solve_ik({arm_name: target}, {arm_name: seed[arm_name]}).get(arm_name)
            return self._arm_target(arm, res, observed[arm_name], seed[arm_name])[1] is None

        lo, hi = 0.0, 1.0
        if not passes(0.0):
            return 0.0
        for _ in range(ADMISSIBLE_SCALE_BISECTIONS):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if passes(mid) else (lo, mid)
        return math.floor(lo * 100.0) / 100.0

    def _workspace_violations(self, commands: Mapping[str, ArmCommand]) -> list[dict[str, Any]]:
        box = self.spec.workspace_box()
        if box is None:
            return []
        lo_a, hi_a = box
        lo, hi = self.spec.workspace_low, self.spec.workspace_high
        low, high = lo_a.tolist(), hi_a.tolist()
        out = []
        for name, cmd in commands.items():
            p = np.asarray(cmd.pose[:3], float)
            # Per step and arm: three Python comparisons cost a tenth of two numpy reductions.
            if any(v < a or v > b for v, a, b in zip(p.tolist(), low, high)):
                out.append(
                    {
                        "arm": name,
                        "error": "target_outside_workspace",
                        "target_position_m": [_r6(v) for v in p],
                        "nearest_admissible_position_m": [_r6(v) for v in np.clip(p, lo_a, hi_a)],
                        "workspace_low": None if lo is None else list(lo),
                        "workspace_high": None if hi is None else list(hi),
                    }
                )
        return out

    def _over_limits(
        self, tracking: Mapping[str, Mapping[str, float]], joint_targets: Mapping[str, FloatArray],
        obs: Observation,
    ) -> bool:
        for arm in self.spec.arms:
            t = tracking[arm.name]
            if t["position_error_m"] > self.tracking_position_m:
                return True
            if t["orientation_error_rad"] > self.tracking_orientation_rad:
                return True
            err = _joint_delta(joint_targets[arm.name], obs.state.arms[arm.name].joints,
                               self._periodic.get(arm.name))
            if err.size and max(map(abs, err.tolist())) > self.tracking_joint_rad:
                return True
        return False

    @staticmethod
    def _rejection(kind: str, index: int, dispatched: int, violations: list[dict[str, Any]]) -> ControllerEvent:
        return ControllerEvent(kind, rejected_action_executed=False, action_index=index,
                               discarded_commands=dispatched - index, violations=tuple(violations))

    def _result(
        self,
        start: int,
        predicted: int,
        dispatched: int,
        steps: list[StepRecord],
        events: list[ControllerEvent],
        observation: Observation,
        *,
        rejected: bool = False,
        interrupted: bool = False,
        terminal: bool = False,
    ) -> ExecutionResult:
        receipt = execution_receipt(
            self.spec, start, [(s.step, s.commands) for s in steps], predicted_steps=predicted,
            dispatched_steps=dispatched, latest_tracking=steps[-1].tracking if steps else {},
            controller_events=events, sampled_steps=[start + len(steps)],
        )
        return ExecutionResult(
            receipt=receipt,
            observation=observation,
            steps=steps,
            interrupted=interrupted,
            rejected=rejected,
            terminal=terminal,
        )


__all__ = [
    "TRACKING_REASON",
    "ExecutionResult",
    "Executor",
    "StepRecord",
    "refusal_summary",
    "tracking_residual",
]
