"""Built-in action-reuse gates. ``none`` always replans (pure replanning, the paper's default)."""

from __future__ import annotations

from .contracts import GateContext
from .types import GateJudgment


class NoGate:
    """Pure replanning: every segment ends in a new model call."""

    name = "none"

    def judge(self, context: GateContext) -> GateJudgment:
        return GateJudgment(approve=False, probability=0.0, reason="gate=none always replans")
