"""The results row: the one declaration of the columns of ``results.jsonl`` and of who reads which.

``ResultsRow``'s fields are a row's keys in file order. Each field's metadata says where else its column
goes: its place among ``results.csv``'s columns, whether it is a setting the run resolved (a task's entry
in ``settings.json``) and one a configuration may ask for differently (kept beside it as
``<name>_requested``), and whether a tracker logs it as a metric or a param of an episode's run or shows
it in its episode table. ``evaluate.result_row`` fills a ``ResultsRow``; the report and the tracking
plugin read the column lists below, made from it, so a new column is one field here.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

_NO_CSV = -1


def _column(*, csv: int = _NO_CSV, setting: bool = False, requestable: bool = False, metric: bool = False,
            param: bool = False, table: bool = False, spliced: bool = False) -> Any:
    """A field's roles. ``csv``: its place among ``results.csv``'s columns (sorted by it; none: not there);
    ``spliced``: a mapping whose items stand in the row in its place (the ``<name>_requested`` keys)."""
    return field(metadata={"csv": csv, "setting": setting, "requestable": requestable, "metric": metric,
                           "param": param, "table": table, "spliced": spliced})


@dataclass(frozen=True)
class ResultsRow:
    """One episode's ``results.jsonl`` line: identity, outcome, settings as resolved, accounting."""

    key: str = _column(param=True, table=True)
    fingerprint: str = _column()
    task: str = _column(csv=0, param=True, table=True)
    category: str = _column(csv=1, param=True, table=True)
    layout: int = _column(csv=2, param=True, table=True)
    seed: int = _column(csv=3, param=True, table=True)
    shots: int = _column(csv=4, setting=True, param=True)
    memory: str = _column(csv=7, param=True)
    gate: str = _column(csv=8, param=True)
    model: str = _column(csv=9, param=True)
    """The model's own ``label``."""
    privileged: bool = _column(csv=10)
    score: float = _column(csv=11, metric=True, table=True)
    stages: list[str] = _column(csv=37)
    success: bool = _column(csv=12, metric=True, table=True)
    steps: int = _column(csv=13, metric=True, table=True)
    step_limit: int = _column(csv=14)
    blocks_per_demo: int = _column(csv=5, setting=True, requestable=True, param=True, table=True)
    memory_slots: int = _column(csv=6, setting=True, requestable=True, param=True, table=True)
    horizon: int = _column(csv=15, setting=True, requestable=True, param=True, table=True)
    plan_rows: int = _column(csv=16, setting=True, requestable=True, param=True)
    window_method: str | None = _column(csv=17, setting=True, requestable=True, param=True)
    demonstrations: list[str] = _column(csv=18, setting=True)
    requested: dict[str, Any] = _column(csv=19, spliced=True)
    """``<name>_requested``: what the configuration asked for where the run resolved otherwise."""
    model_calls: int = _column(csv=22, metric=True, table=True)
    executed_chunks: int = _column(csv=23, metric=True)
    rejected_calls: int = _column(csv=24, metric=True)
    safety_holds: int = _column(csv=25, metric=True)
    ended_by: str = _column(csv=20, param=True, table=True)
    budget_limit: str | None = _column(csv=21)
    tokens_in: int = _column(csv=26, metric=True, table=True)
    tokens_cached: int = _column(csv=27, metric=True, table=True)
    tokens_cache_write: int = _column()
    tokens_out: int = _column(csv=28, metric=True)
    tokens_reasoning: int = _column()
    tokens_estimated: bool = _column(csv=29)
    cache_hit_rate: float | None = _column(csv=30, metric=True)
    cost_usd: float | None = _column(csv=31, metric=True, table=True)
    gate_cost_usd: float | None = _column()
    failed_attempts: int = _column()
    api_seconds: float = _column(csv=32, metric=True)
    wall_seconds: float = _column(csv=33, metric=True)
    cache_hit_per_call: list[float | None] = _column()
    cacheable_share_per_call: list[float | None] = _column()
    images_per_request: list[int] = _column()
    max_images_per_request: int = _column(csv=34)
    prefix_checks: int = _column(csv=35)
    prefix_breaks: int = _column(csv=36)
    reused_steps: int = _column()
    gate_calls: int = _column()
    gate_approvals: int = _column()
    gate_seconds: float = _column()
    gate_tokens_in: int = _column()
    gate_tokens_out: int = _column()
    gate_api_seconds: float = _column()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.requested) - set(REQUESTED_KEYS))
        if unknown:
            raise ValueError(f"ResultsRow.requested holds {unknown}; it takes only {list(REQUESTED_KEYS)}")

    def as_json(self) -> dict[str, Any]:
        """The row as ``results.jsonl`` holds it: the fields in order, ``requested``'s items in its place."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.metadata["spliced"]:
                out.update((k, value[k]) for k in REQUESTED_KEYS if k in value)
            else:
                out[f.name] = value
        return out


def _names(role: str) -> tuple[str, ...]:
    return tuple(f.name for f in fields(ResultsRow) if f.metadata[role])


#: The settings every row states as the run resolved them (``evaluate.resolved_settings``, and ``shots``).
RESOLVED_KEYS = _names("setting")
#: Where the configuration asked for a resolved setting differently, the row keeps the request under these.
REQUESTED_KEYS = tuple(f"{name}_requested" for name in _names("requestable"))
#: Row keys a tracker logs as the metrics of an episode's run.
METRIC_COLUMNS = _names("metric")
#: Row keys a tracker logs as the params of an episode's run.
PARAM_COLUMNS = _names("param")
#: Row keys of a tracker's per-episode table.
TABLE_COLUMNS = _names("table")
#: ``results.csv``'s columns, in order.
CSV_COLUMNS = tuple(
    name
    for f in sorted((f for f in fields(ResultsRow) if f.metadata["csv"] != _NO_CSV), key=lambda f: f.metadata["csv"])
    for name in (REQUESTED_KEYS if f.metadata["spliced"] else (f.name,))
)

__all__ = ["CSV_COLUMNS", "METRIC_COLUMNS", "PARAM_COLUMNS", "REQUESTED_KEYS", "RESOLVED_KEYS", "TABLE_COLUMNS",
           "ResultsRow"]
