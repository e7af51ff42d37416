"""What the episode loop tells the model about a call it did not simply execute.

The executor writes the receipt of an executed chunk (``ExecutionReceipt``) and validation the
receipt of a refused one (``InvalidActionReceipt``). This module writes the rest the model reads in
its next request: a plan run in several gate-approved segments merged into one receipt, the receipt
of a reply without an act call (``NoCallReceipt``) and of a local safety hold
(``SafetyHoldReceipt``), both typed until a request shows them as user texts
(``grammar.notice_message``), a gate vote, and the excerpt an oversized invalid call is replayed as.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from .execution import ExecutionResult, refusal_summary
from .grammar import HOLD_ARM_TARGETS, HOLD_GRIPPER_TARGETS, execution_receipt
from .types import ActCall, GateJudgment

#: Longest gate reason kept in a receipt's ``gate_votes`` (a model-backed gate may write paragraphs).
VOTE_REASON_CHARS = 200

NO_CALL_RECOVERY = (
    "No motion occurred. Reply with exactly one act tool call computed from the SAME latest observation."
)

MAX_REPLAYED_ARGUMENTS = 4000
"""Longest invalid ``act`` argument string replayed verbatim in later requests (characters)."""


def gate_vote(step: int, judgment: GateJudgment) -> dict[str, Any]:
    return {
        "step": step,
        "approve": bool(judgment.approve),
        "probability": round(float(judgment.probability), 4),
        "reason": str(judgment.reason)[:VOTE_REASON_CHARS],
    }


def merge_segments(spec: Any, segments: Sequence[ExecutionResult], offsets: Sequence[int],
                   predicted: int, reused: int, votes: list[dict[str, Any]]) -> ExecutionResult:
    """One receipt for a plan executed in several segments, as if it were one chunk.

    Row indices in controller events are shifted to the plan's rows, so the model reads them
    against the act call it sent.
    """
    if len(segments) == 1 and not votes:
        return segments[0]
    first, last = segments[0], segments[-1]
    steps = [s for seg in segments for s in seg.steps]
    events = [replace(e, action_index=e.action_index + offset) if offset and e.action_index is not None else e
              for seg, offset in zip(segments, offsets) for e in seg.receipt.controller_events or []]
    start = first.receipt.start_step
    receipt = execution_receipt(
        spec, start, [(s.step, s.commands) for s in steps], predicted_steps=predicted,
        dispatched_steps=sum(seg.receipt.dispatched_steps for seg in segments),
        latest_tracking=steps[-1].tracking if steps else {}, controller_events=events,
        sampled_steps=[start + len(steps)], reused_steps=reused, gate_votes=votes,
    )
    return ExecutionResult(receipt=receipt, observation=last.observation, steps=steps,
                           interrupted=last.interrupted, rejected=last.rejected, terminal=last.terminal)


@dataclass(frozen=True)
class NoCallReceipt:
    """Zero-step receipt for a reply without a usable ``act`` call (no tool call, arguments that are not text).

    The model reads it as a user text after the exchanges of the same observation (``grammar.notice_message``)."""

    observation_step: int
    detail: str
    """Why the reply held no call (the backend's reason); the first 500 characters are shown."""

    def to_json(self) -> dict[str, Any]:
        return {"executed": False, "executed_steps": 0, "observation_step": self.observation_step,
                "error": "no_valid_act_call", "detail": self.detail[:500], "recovery": NO_CALL_RECOVERY}


@dataclass(frozen=True)
class SafetyHoldReceipt:
    """The receipt of a local safety hold: the arm held at its last target for one step, and why each proposal failed."""

    start_step: int
    reason: str
    refusals: tuple[str, ...] = ()
    """One phrase per refused proposal from ``start_step``, in order (``execution.refusal_summary``)."""

    @classmethod
    def after(cls, start: int, reason: str, refused: Sequence[Mapping[str, Any]] = ()) -> SafetyHoldReceipt:
        """The hold after the zero-step receipts ``refused`` (JSON objects, as the model read them)."""
        return cls(start, reason, tuple(refusal_summary(r) for r in refused))

    def to_json(self) -> dict[str, Any]:
        start, why = self.start_step, "; ".join(f"call {i + 1}: {r}" for i, r in enumerate(self.refusals))
        return {
            "type": "local_safety_hold_result",
            "executed": True,
            "executed_step_interval": [start, start + 1],
            "arm_targets": HOLD_ARM_TARGETS,
            "gripper_targets": HOLD_GRIPPER_TARGETS,
            "reason": self.reason,
            "summary": f"The arm is held at its last target for one step after {len(self.refusals) or 'repeated'} refused "
            f"proposals from step {start}" + (f": {why}." if why else "."),
            "recovery": "The rejected proposals were not executed. Replan from the observation below "
            "with smaller increments, inside the stated bounds and workspace.",
        }


def replayable(call: ActCall) -> ActCall:
    """The call as later requests show it: an oversized invalid payload is cut to a marked excerpt.

    The model still sees what it sent and why it was refused, without re-sending megabytes on
    every correction; the full reply stays in the run directory (``replies/NNNN.json``).
    """
    if len(call.arguments) <= MAX_REPLAYED_ARGUMENTS:
        return call
    excerpt = json.dumps({
        "truncated_invalid_arguments": call.arguments[: MAX_REPLAYED_ARGUMENTS // 2],
        "original_length_chars": len(call.arguments),
    })
    return replace(call, arguments=excerpt)


__all__ = [
    "MAX_REPLAYED_ARGUMENTS",
    "NO_CALL_RECOVERY",
    "NoCallReceipt",
    "SafetyHoldReceipt",
    "gate_vote",
    "merge_segments",
    "replayable",
]
