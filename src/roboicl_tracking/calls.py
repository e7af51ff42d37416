"""What the trackers log besides the results row: per-call metrics read from an episode's files, run params.

Every model call of an episode left ``replies/NNNN.json`` (its usage: tokens, cached share,
latency, cost) and a receipt line in ``receipts.jsonl`` (the steps it executed); ``progress.jsonl``
holds the staged score after each control step. ``episode_calls`` joins them into one record per
call, so MLflow and W&B can draw curves over calls (step = the call's index). The run's params
are the settings the run was given (task(s), layouts, seed, the model as the results name it)
and, for what a run resolves itself (``blocks_per_demo``, ``memory_slots``, ``horizon``,
``plan_rows``, ``window_method``), what
the results rows say.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

#: Per-call metric name -> the reply usage field it is read from (``score`` comes from progress).
CALL_USAGE = {"tokens_in": "input_tokens", "tokens_cached": "cached_input_tokens", "tokens_out": "output_tokens",
              "cache_hit_rate": "cache_hit_rate", "latency_s": "latency_s", "cost_usd": "cost_usd"}
#: Results-row values the run resolves itself: reported from the rows, never from the request.
RESOLVED = ("blocks_per_demo", "memory_slots", "horizon", "plan_rows", "window_method")
#: Files of an episode directory stored with its tracked run.
EPISODE_FILES = ("video.mp4", "viewer.html")


def number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    return float(value) if isinstance(value, (int, float)) else None


def _jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:  # a line torn by a kill
            continue
    return out


def episode_calls(episode_dir: Path) -> list[dict[str, float]]:
    """One metrics dict per model call of the episode, in call order (``call`` is its index)."""
    scores = {int(p["step"]): float(p.get("score") or 0.0) for p in _jsonl(episode_dir / "progress.jsonl")
              if isinstance(p.get("step"), int)}
    ends: dict[int, int] = {}
    for line in _jsonl(episode_dir / "receipts.jsonl"):
        interval = (line.get("receipt") or {}).get("executed_step_interval") or []
        if isinstance(line.get("call"), int) and len(interval) == 2 and isinstance(interval[1], int):
            ends[line["call"]] = max(ends.get(line["call"], 0), interval[1])
    calls = []
    for path in sorted((episode_dir / "replies").glob("*.json")):
        try:
            reply = json.loads(path.read_text(encoding="utf-8"))
            index = int(path.stem)
        except ValueError:
            continue
        usage = reply.get("usage") or {}
        metrics = {"call": float(index)}
        for name, field in CALL_USAGE.items():
            if (value := number(usage.get(field))) is not None:
                metrics[name] = value
        metrics["failed"] = float(bool(reply.get("error")))
        if index in ends:  # the score the episode had reached when the call's steps were done
            reached = [s for step, s in scores.items() if step <= ends[index]]
            if reached:
                metrics["score"] = max(reached)
        calls.append(metrics)
    return calls


def _one(values: Iterable[Any]) -> Any:
    """The value every row shares, or the sorted distinct values joined (``8,11``)."""
    distinct = sorted({v for v in values if v is not None}, key=str)
    if not distinct:
        return None
    return distinct[0] if len(distinct) == 1 else ",".join(map(str, distinct))


def model_label(settings: Any) -> str | None:
    """The model as the run names it (its own ``label``, in ``settings.json`` before the first episode
    starts), else the model plugin's name."""
    from roboicl_core.report import SETTINGS_JSON

    try:
        recorded = json.loads((Path(settings.run_dir) / SETTINGS_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError, AttributeError):
        recorded = None
    label = recorded.get("model") if isinstance(recorded, Mapping) else None
    return str(label) if label else getattr(settings, "model", None)


def run_params(settings: Any, rows: Iterable[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """The run's params: what it was given, and what the results rows say it resolved."""
    rows = list(rows)
    params: dict[str, Any] = {
        "embodiment": getattr(settings, "embodiment", None),
        "tasks": ",".join(t.name for t in getattr(settings, "tasks", ()) or ()) or None,
        "layouts": ",".join(map(str, getattr(settings, "layouts", ()) or ())) or None,
        "seed": getattr(settings, "seed", None),
        "model": _one(r.get("model") for r in rows) or model_label(settings),
        "model_backend": getattr(settings, "model", None),
        "memory": getattr(settings, "memory", None),
        "shots": getattr(settings, "shots", None),
        "gate": getattr(settings, "gate", None),
    }
    for key in RESOLVED:
        params[key] = _one(r.get(key) for r in rows)
    return {k: v for k, v in params.items() if v is not None}
