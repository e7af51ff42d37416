"""Spending limits: per episode (calls, input tokens, cost, consecutive refusals) and per run (cost).

``budget.*`` in the config; ``null`` is unlimited. The episode loop checks the episode limits before
every model call, so an episode that reaches one ends before the next call with its score as it
stands (``ended_by: "budget"`` and ``budget_limit`` naming the knob). The run limit is checked
between episodes: the suite stops after the episode in flight and raises :class:`RunBudgetReached`.

Budgets never enter the resume fingerprint, so rerunning the same command with a larger budget
resumes the run directory: finished episodes (including those a budget ended) are skipped.

Cost is ``Usage.cost_usd``, which the litellm backend fills from litellm's price map; calls without
a known price add nothing to it, so for such models only ``max_calls`` and ``max_input_tokens`` bind.
A provider's usage figures are not taken on trust: the backend counts invalid ones (negative, NaN,
absurdly large) conservatively (see ``provider_kit.usage``), and here an episode cost that is not
a number counts as reached, while a recorded row's cost that is negative or not a number counts 0
(as an unknown price does), so no row can lower the run's total.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from .types import Usage

#: The knobs under ``budget`` (config names), in the order they are checked.
EPISODE_LIMITS = ("max_calls", "max_input_tokens", "max_cost_usd")
KNOBS = (*EPISODE_LIMITS, "run_max_cost_usd", "max_consecutive_refusals")


@dataclass(frozen=True)
class Budget:
    """Spending limits; ``None`` is unlimited (the default for every field)."""

    max_calls: int | None = None
    """Most model calls per episode."""
    max_input_tokens: int | None = None
    """Most input tokens per episode (policy and gate together, cached tokens included)."""
    max_cost_usd: float | None = None
    """Most US dollars per episode (policy and gate together, calls with a known price)."""
    run_max_cost_usd: float | None = None
    """Most US dollars per run directory (every finished episode of the current settings)."""
    max_consecutive_refusals: int | None = None
    """Most model calls in a row that move nothing (invalid, no act call, nothing executable)."""

    def episode_limit(self, calls: int, spent: Usage) -> str | None:
        """The knob (``"budget.max_calls"``, ...) an episode has reached before its next call, if any."""
        if self.max_calls is not None and calls >= self.max_calls:
            return "budget.max_calls"
        if self.max_input_tokens is not None and spent.input_tokens >= self.max_input_tokens:
            return "budget.max_input_tokens"
        if (self.max_cost_usd is not None and spent.cost_usd is not None
                and not spent.cost_usd < self.max_cost_usd):  # NaN: not known to be below the limit
            return "budget.max_cost_usd"
        return None

    @property
    def limits_cost(self) -> bool:
        return self.max_cost_usd is not None or self.run_max_cost_usd is not None


def _dollars(value: Any) -> float:
    """A recorded cost as dollars to add up: unknown, negative or not a number counts 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:  # NaN is not > 0
        return 0.0
    return float(value) if isinstance(value, float) or value < 1e300 else math.inf


def row_cost(row: Mapping[str, Any]) -> float:
    """US dollars one ``results.jsonl`` row spent (policy and gate; an unknown price counts 0)."""
    return _dollars(row.get("cost_usd")) + _dollars(row.get("gate_cost_usd"))


def run_cost(rows: Iterable[Mapping[str, Any]]) -> float:
    return sum(row_cost(r) for r in rows)


class RunBudgetReached(Exception):
    """The run's accumulated cost reached ``budget.run_max_cost_usd``; the suite stopped cleanly.

    Every episode that finished is in ``results.jsonl``; ``rows`` holds them (current settings).
    """

    def __init__(self, spent: float, cap: float, left: int, rows: list[dict[str, Any]],
                 run_dir: str) -> None:
        self.spent, self.cap, self.left, self.rows, self.run_dir = spent, cap, left, rows, run_dir
        super().__init__(self.line())

    def line(self) -> str:
        """One line: what happened and how to continue."""
        suggest = max(2 * self.cap, self.spent + self.cap)
        return (
            f"the run stopped at its cost budget: ${self.spent:.4f} spent of "
            f"budget.run_max_cost_usd={self.cap:g}, {self.left} episode(s) not run; to continue, rerun "
            f"the same command with a higher budget.run_max_cost_usd (e.g. "
            f"budget.run_max_cost_usd={suggest:.4g}) and finished episodes are skipped "
            f"(run directory: {self.run_dir})"
        )


__all__ = ["Budget", "EPISODE_LIMITS", "KNOBS", "RunBudgetReached", "row_cost", "run_cost"]
