"""The action horizon H (rows per ``act`` call) from a task's step limit.

The reference stores H per task; its table is reproduced by thresholds on the step limit T, so a
new task gets a sensible H without an entry anywhere: longer tasks get longer chunks, which keeps
the number of model calls per episode roughly flat. A run resolves it once per task
(``EpisodeSettings.for_task``, called by ``settings.resolve``); everything else reads the result.
"""

from __future__ import annotations

#: (largest step limit, horizon) in increasing order; limits above the last entry get the maximum.
HORIZON_TABLE: tuple[tuple[int, int], ...] = ((400, 5), (700, 10), (1100, 15), (1600, 20))
MAX_HORIZON = 25


def horizon_for(step_limit: int) -> int:
    """H for a task with ``step_limit`` control steps (≤400→5, ≤700→10, ≤1100→15, ≤1600→20, else 25)."""
    for limit, horizon in HORIZON_TABLE:
        if step_limit <= limit:
            return horizon
    return MAX_HORIZON


def resolve_horizon(setting: int | str | None, step_limit: int) -> int:
    """The configured horizon: ``"auto"``/``None`` derives it from ``step_limit``, an integer is used as is."""
    if setting is None or (isinstance(setting, str) and setting.strip().lower() == "auto"):
        return horizon_for(step_limit)
    if isinstance(setting, bool):
        raise ValueError(f"horizon must be 'auto' or a positive integer, got {setting!r}")
    try:
        value = int(setting)
    except (TypeError, ValueError):
        raise ValueError(
            f"horizon must be 'auto' or a positive integer, got {setting!r}; set horizon=auto or horizon=10"
        ) from None
    if isinstance(setting, float) and value != setting:
        raise ValueError(f"horizon must be a whole number of steps, got {setting!r}")
    if value < 1:
        raise ValueError(f"horizon must be at least 1, got {value}; set horizon=auto or horizon=10")
    return value


__all__ = ["HORIZON_TABLE", "MAX_HORIZON", "horizon_for", "resolve_horizon"]
