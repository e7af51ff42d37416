"""``gate=jev``: a calibrated rule-based judge of reusing the next plan segment.

Hard conditions (any one fails → probability 0, replan):

* no controller event in the last segment (rejection, interruption, veto);
* enough plan rows left for the next segment (``min_remaining_rows``, default a full segment);
* each arm still holds the gripper command the plan gave, and (``gripper_change: replan``) the next
  segment opens or closes no gripper: grasps and releases are where a fresh look pays.

(How many segments of one plan may be reused at most is the loop's ``max_reused_segments``, so a
capped plan costs no gate call.)

Soft conditions give margins in ``(-inf, 1]``: ``1 - worst_residual / limit`` for the EE position and
orientation tracking residuals of the last segment (1: perfect tracking, 0: at the limit). Each
margin maps to a probability ``sigmoid(margin / temperature)`` and the judgment's probability is
their product (each condition must hold for the reused rows to be as good as a fresh plan). The
gate approves when that probability reaches ``threshold``. ``temperature`` sets the calibration:
at a margin of 0 a condition is a coin flip; the default 0.15 makes a residual at half its limit
worth 0.97.
"""

from __future__ import annotations

import math

from roboicl_core.contracts import GateContext
from roboicl_core.types import GateJudgment

from .facts import arm_facts


class GateConfigError(ValueError):
    """A gate option that cannot work; the message names the option and a valid value."""


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise GateConfigError(f"gate.{name}={value!r} is not valid; use a number > 0.")
    return float(value)


def check_threshold(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise GateConfigError(f"gate.threshold={value!r} is not valid; use a probability in [0, 1].")
    return float(value)


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


GRIPPER_CHANGE = ("replan", "allow")


class JevGate:
    """Rule-based Jev-style judge: controller events, tracking, gripper intent, plan rows left.

    Options:
        threshold: approve when the probability reaches this
        max_position_error_m: per-arm EE tracking residual limit over the last segment
        max_orientation_error_rad: per-arm EE orientation residual limit over the last segment
        temperature: calibration: p = prod sigmoid((1 - residual/limit) / temperature)
        min_remaining_rows: plan rows needed for the next segment; null: a full segment (H)
        gripper_change: replan | allow: a grasp/release in the next segment forces a replan
    """

    # Defaults from the bimanual ViperX arms under the scripted expert: while moving, the EE lags
    # its command by about one step (p90 0.015 m, 0.06 rad), which is tracking, not trouble.

    name = "jev"

    def __init__(
        self,
        threshold: float = 0.7,
        max_position_error_m: float = 0.025,
        max_orientation_error_rad: float = 0.15,
        temperature: float = 0.15,
        min_remaining_rows: int | None = None,
        gripper_change: str = "replan",
    ) -> None:
        self.threshold = check_threshold(threshold)
        self.max_position_error_m = _positive("max_position_error_m", max_position_error_m)
        self.max_orientation_error_rad = _positive("max_orientation_error_rad", max_orientation_error_rad)
        self.temperature = _positive("temperature", temperature)
        if min_remaining_rows is not None and (isinstance(min_remaining_rows, bool)
                                               or not isinstance(min_remaining_rows, int) or min_remaining_rows < 1):
            raise GateConfigError(
                f"gate.min_remaining_rows={min_remaining_rows!r} is not valid; use null or an integer >= 1."
            )
        self.min_remaining_rows = min_remaining_rows
        if gripper_change not in GRIPPER_CHANGE:
            raise GateConfigError(f"gate.gripper_change={gripper_change!r} is not valid; use replan or allow.")
        self.gripper_change = gripper_change

    def veto(self, context: GateContext) -> str | None:
        """The first hard condition that fails, in words (``None``: all hold)."""
        if context.controller_events:
            kinds = ", ".join(str(e.get("type", "event")) for e in context.controller_events)
            return f"controller event in the last segment ({kinds})"
        need = self.min_remaining_rows or int(context.segment_length)
        left = len(context.remaining_rows)
        if left < need:
            return f"{left} plan rows left, fewer than the {need} a segment needs"
        for arm in arm_facts(context):
            if not arm.gripper_consistent:
                return (f"{arm.name} gripper command {arm.gripper_command:g} differs from the plan's "
                        f"{arm.planned_gripper:g}")
            if self.gripper_change == "replan" and arm.gripper_changes:
                return f"the next segment opens or closes the {arm.name} gripper"
        return None

    def margins(self, context: GateContext) -> dict[str, float]:
        """Soft-condition margins per arm: ``1 - worst residual / limit``."""
        out: dict[str, float] = {}
        for arm in arm_facts(context):
            out[f"{arm.name}.position"] = 1.0 - arm.position_error_m / self.max_position_error_m
            out[f"{arm.name}.orientation"] = 1.0 - arm.orientation_error_rad / self.max_orientation_error_rad
        return out

    def probability(self, margins: dict[str, float]) -> float:
        p = 1.0
        for m in margins.values():
            p *= _sigmoid(m / self.temperature)
        return p

    def judge(self, context: GateContext) -> GateJudgment:
        reason = self.veto(context)
        if reason is not None:
            return GateJudgment(approve=False, probability=0.0, reason=reason)
        margins = self.margins(context)
        p = self.probability(margins)
        worst = min(margins, key=margins.get) if margins else None
        detail = f"weakest margin {worst} {margins[worst]:.2f}" if worst else "no tracking to judge"
        if p >= self.threshold:
            return GateJudgment(approve=True, probability=p, reason=f"tracking within limits; {detail}")
        return GateJudgment(approve=False, probability=p,
                            reason=f"p={p:.2f} below threshold {self.threshold:g}; {detail}")


__all__ = ["GRIPPER_CHANGE", "GateConfigError", "JevGate", "check_threshold"]
