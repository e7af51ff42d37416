"""Pure replanning vs gated reuse as the paper's Tables 3 and 7, from ``results.jsonl`` rows.

Table 3: per task, complete-task successes per condition and the paired completion time (wall
seconds summed over layouts both conditions solved). Table 7: per task and condition, successes,
model calls, API seconds, tokens, gate votes / reused steps, and the gate's own cost.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

Rows = Sequence[Mapping[str, Any]]


def _by(rows: Rows, key: str) -> dict[Any, list[Mapping[str, Any]]]:
    out: dict[Any, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        out[r[key]].append(r)
    return out


def condition_totals(rows: Rows) -> dict[str, Any]:
    """Totals over one condition's episodes of one task (the columns of Table 7)."""
    calls = sum(r["model_calls"] for r in rows)
    gate_calls = sum(r.get("gate_calls", 0) for r in rows)
    gate_s = sum(r.get("gate_seconds", 0.0) for r in rows)
    return {
        "episodes": len(rows),
        "successes": sum(1 for r in rows if r["success"]),
        "mean_score": sum(r["score"] for r in rows) / len(rows) if rows else None,
        "steps": sum(r["steps"] for r in rows),
        "model_calls": calls,
        "api_seconds": sum(r["api_seconds"] for r in rows),
        "tokens": sum(r["tokens_in"] + r["tokens_out"] for r in rows),
        "tokens_estimated": any(r.get("tokens_estimated") for r in rows),
        "gate_calls": gate_calls,
        "gate_approvals": sum(r.get("gate_approvals", 0) for r in rows),
        "reused_steps": sum(r.get("reused_steps", 0) for r in rows),
        "gate_seconds": gate_s,
        "gate_ms_per_call": 1000.0 * gate_s / gate_calls if gate_calls else None,
        "gate_tokens": sum(r.get("gate_tokens_in", 0) + r.get("gate_tokens_out", 0) for r in rows),
        "wall_seconds": sum(r["wall_seconds"] for r in rows),
    }


def paired_wall(base: Rows, other: Rows) -> tuple[float, float, int]:
    """Wall seconds summed over layouts successful in both conditions: (base, other, n)."""
    a = {r["layout"]: r for r in base if r["success"]}
    b = {r["layout"]: r for r in other if r["success"]}
    both = sorted(set(a) & set(b))
    return sum(a[k]["wall_seconds"] for k in both), sum(b[k]["wall_seconds"] for k in both), len(both)


def comparison(results: Mapping[str, Rows], baseline: str) -> dict[str, dict[str, Any]]:
    """Per task: per condition totals plus paired wall time and call savings against ``baseline``."""
    tasks = sorted({r["task"] for rows in results.values() for r in rows})
    out: dict[str, dict[str, Any]] = {}
    for task in tasks:
        per = {c: [r for r in rows if r["task"] == task] for c, rows in results.items()}
        entry: dict[str, Any] = {"conditions": {c: condition_totals(rs) for c, rs in per.items()}}
        base_calls = entry["conditions"][baseline]["model_calls"]
        for c, rs in per.items():
            if c == baseline:
                continue
            tot = entry["conditions"][c]
            tot["paired_wall"] = paired_wall(per[baseline], rs)
            tot["calls_saved"] = 1.0 - tot["model_calls"] / base_calls if base_calls else None
        out[task] = entry
    return out


def _fmt_int(n: float) -> str:
    return f"{int(round(n)):,}"


def table3(comp: Mapping[str, Any], baseline: str) -> str:
    conds = [c for c in next(iter(comp.values()))["conditions"]] if comp else []
    others = [c for c in conds if c != baseline]
    head = ["Task", *conds, *[f"Paired wall s {baseline}/{c}" for c in others]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task, e in comp.items():
        cells = [task]
        for c in conds:
            t = e["conditions"][c]
            cells.append(f"{t['successes']}/{t['episodes']}")
        for c in others:
            a, b, n = e["conditions"][c]["paired_wall"]
            cells.append(f"{a:.1f}/{b:.1f} (n={n})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table7(comp: Mapping[str, Any]) -> str:
    head = ["Task", "Condition", "Success", "Calls", "Calls saved", "API s", "Tokens", "Gate votes / reused steps",
            "Gate ms/call", "Steps", "Wall s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for task, e in comp.items():
        for i, (c, t) in enumerate(e["conditions"].items()):
            saved = t.get("calls_saved")
            cells = [
                task if i == 0 else "", c, f"{t['successes']}/{t['episodes']}", str(t["model_calls"]),
                "-" if saved is None else f"{100 * saved:.0f}%", f"{t['api_seconds']:.1f}",
                _fmt_int(t["tokens"]) + ("*" if t["tokens_estimated"] else ""),
                f"{t['gate_calls']} / {t['reused_steps']}",
                "-" if t["gate_ms_per_call"] is None else f"{t['gate_ms_per_call']:.3f}",
                str(t["steps"]), f"{t['wall_seconds']:.1f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["comparison", "condition_totals", "paired_wall", "table3", "table7"]
