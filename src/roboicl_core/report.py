"""Tables and figures from a run directory's ``results.jsonl``.

Overall is the unweighted mean of task means (the paper's definition), not the mean of episodes.
``write_reports(run_dir)`` is what the ``report`` command calls, so a summary can always be rebuilt
from files alone.
"""

from __future__ import annotations

import csv
import io
import json
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .artifacts import atomic_write_json, atomic_write_text, read_jsonl
from .results import CSV_COLUMNS, REQUESTED_KEYS, RESOLVED_KEYS
from .types import TASK_CATEGORIES

SETTINGS_JSON = "settings.json"
"""The run's resolved settings, written by the run (``evaluate``) beside ``results.jsonl``."""


def task_settings(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task, the settings its episodes ran with (their rows' resolved keys and requested values).

    Every episode of a task shares its TRAIN bundle, so its first row speaks for it; rows from before
    these keys existed contribute what they hold.
    """
    tasks: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r["task"] not in tasks:
            tasks[r["task"]] = {k: r[k] for k in (*RESOLVED_KEYS, *REQUESTED_KEYS) if k in r}
    return tasks


def run_settings(run_dir: str | Path, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The run's ``settings.json`` (what it resolved), completed from the rows for tasks it lacks.

    A file of other settings (an older fingerprint in a reused directory) is not used; a run from
    before the file existed reads its rows alone.
    """
    record: dict[str, Any] = {}
    try:
        loaded = json.loads((Path(run_dir) / SETTINGS_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        loaded = None
    fingerprint = rows[-1].get("fingerprint") if rows else None
    if isinstance(loaded, dict) and (fingerprint is None or loaded.get("fingerprint") == fingerprint):
        record = loaded
    tasks = task_settings(rows)
    tasks.update(record.get("tasks") or {})
    return {**record, "tasks": dict(sorted(tasks.items()))}


def settings_markdown(settings: dict[str, Any]) -> str:
    """The ``## Settings`` section: per task K, J, B, H, P, window method and demonstrations as run."""
    tasks = settings.get("tasks") or {}
    if not tasks:
        return ""
    out = ["## Settings (as the run resolved them)", "",
           "| task | K | J | B | H | P | windows | demonstrations |", "|---|---:|---:|---:|---:|---:|---|---|"]
    requested = []
    for name, t in tasks.items():
        demos = ", ".join(map(str, t.get("demonstrations") or [])) or "-"
        out.append(f"| {name} | {_f(t.get('shots'))} | {_f(t.get('blocks_per_demo'))} | {_f(t.get('memory_slots'))} | "
                   f"{_f(t.get('horizon'))} | {_f(t.get('plan_rows'))} | {_f(t.get('window_method'))} | {demos} |")
        asked = [f"{k.removesuffix('_requested')}={t[k]}" for k in REQUESTED_KEYS if k in t]
        if asked:
            requested.append(f"{name}: " + ", ".join(asked))
    if requested:
        out += ["", "Requested where the run resolved otherwise: " + "; ".join(requested) + "."]
    return "\n".join(out) + "\n"


def _mean(values: Iterable[float]) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def ended_by(row: dict[str, Any]) -> str:
    """How an episode ended, with the budget knob when one did: ``budget (budget.max_calls)``.

    Rows from before ``ended_by`` existed read ``success`` or ``step_limit`` from their outcome.
    """
    how = row.get("ended_by") or ("success" if row.get("success") else "step_limit")
    return f"{how} ({row['budget_limit']})" if how == "budget" and row.get("budget_limit") else how


def ended_by_counts(rows: Sequence[dict[str, Any]]) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for r in rows:
        counts[ended_by(r)] += 1
    return dict(sorted(counts.items()))


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Task means, category means and Overall (unweighted mean of task means) plus resources."""
    by_task: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_task[r["task"]].append(r)
    tasks = {}
    for name, rs in sorted(by_task.items()):
        tasks[name] = {
            "category": rs[0]["category"],
            "episodes": len(rs),
            "mean_score": _mean(r["score"] for r in rs),
            "success_rate": _mean(1.0 if r["success"] else 0.0 for r in rs),
            "mean_steps": _mean(r["steps"] for r in rs),
            "mean_model_calls": _mean(r["model_calls"] for r in rs),
            "mean_tokens_in": _mean(r["tokens_in"] for r in rs),
            "mean_tokens_cached": _mean(r["tokens_cached"] for r in rs),
            "mean_tokens_out": _mean(r["tokens_out"] for r in rs),
            "mean_api_seconds": _mean(r["api_seconds"] for r in rs),
            "mean_wall_seconds": _mean(r["wall_seconds"] for r in rs),
        }
    categories = {}
    for cat in [*TASK_CATEGORIES, *sorted({t["category"] for t in tasks.values()} - set(TASK_CATEGORIES))]:
        means = [t["mean_score"] for t in tasks.values() if t["category"] == cat]
        if means:
            categories[cat] = _mean(means)
    total_in = sum(r["tokens_in"] for r in rows)
    total_cached = sum(r["tokens_cached"] for r in rows)
    return {
        "episodes": len(rows),
        "tasks": tasks,
        "categories": categories,
        "overall": _mean(t["mean_score"] for t in tasks.values()),
        "resources": {
            "model_calls": sum(r["model_calls"] for r in rows),
            "tokens_in": total_in,
            "tokens_cached": total_cached,
            "tokens_out": sum(r["tokens_out"] for r in rows),
            "cache_hit_rate": total_cached / total_in if total_in else None,
            "tokens_estimated": any(r.get("tokens_estimated") for r in rows),
            "api_seconds": sum(r["api_seconds"] for r in rows),
            "wall_seconds": sum(r["wall_seconds"] for r in rows),
            "cost_usd": sum(r["cost_usd"] for r in rows if r.get("cost_usd") is not None) or None,
            "gate_cost_usd": sum(r["gate_cost_usd"] for r in rows if r.get("gate_cost_usd") is not None) or None,
            "prefix_checks": sum(r.get("prefix_checks", 0) for r in rows),
            "prefix_breaks": sum(r.get("prefix_breaks", 0) for r in rows),
        },
        "privileged": any(r.get("privileged") for r in rows),
        "ended_by": ended_by_counts(rows),
    }


def resource_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (task, shots): the paper's Table 5 columns, each averaged over that group's episodes.

    Tokens are input plus output; the KV-cache hit rate is the token-weighted cached share of
    input; calls count completed model requests and chunks count executed tool calls.
    """
    groups: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["task"], r["shots"])].append(r)
    out = []
    for (task, shots), rs in sorted(groups.items()):
        tin = sum(r["tokens_in"] for r in rs)
        out.append({
            "task": task,
            "shots": shots,
            "episodes": len(rs),
            "score": _mean(r["score"] for r in rs),
            "tokens_m": _mean((r["tokens_in"] + r["tokens_out"]) / 1e6 for r in rs),
            "cache_hit_pct": 100.0 * sum(r["tokens_cached"] for r in rs) / tin if tin else None,
            "calls": _mean(r["model_calls"] for r in rs),
            "chunks": _mean(r["executed_chunks"] for r in rs),
            "api_min": _mean(r["api_seconds"] / 60 for r in rs),
            "wall_min": _mean(r["wall_seconds"] / 60 for r in rs),
        })
    return out


def hit_rate_by_call(rows: Sequence[dict[str, Any]]) -> dict[str, float | None]:
    """Pooled first-call hit rate and the rate over calls six onward (paper §4.3), from per-call rates."""
    first = [r["cache_hit_per_call"][0] for r in rows
             if r.get("cache_hit_per_call") and r["cache_hit_per_call"][0] is not None]
    later = [h for r in rows for h in (r.get("cache_hit_per_call") or [])[5:] if h is not None]
    return {"first_call": _mean(first), "calls_6_onward": _mean(later)}


def _f(x: Any, digits: int = 1) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def episode_table(rows: Sequence[dict[str, Any]]) -> str:
    head = "| task | layout | score | success | ended by | steps | calls | tokens in (cached) | cost USD | wall s |\n"
    head += "|---|---:|---:|:---:|---|---:|---:|---:|---:|---:|\n"
    lines = [
        f"| {r['task']} | {r['layout']} | {_f(float(r['score']))} | {'yes' if r['success'] else 'no'} | "
        f"{ended_by(r)} | {r['steps']} | {r['model_calls']} | {r['tokens_in']} ({r['tokens_cached']}) | "
        f"{_f(r.get('cost_usd'), 4)} | {_f(r['wall_seconds'])} |"
        for r in sorted(rows, key=lambda r: (r["task"], r["layout"]))
    ]
    return head + "\n".join(lines) + "\n"


def summary_markdown(rows: Sequence[dict[str, Any]], title: str = "RoboICL run",
                     settings: dict[str, Any] | None = None) -> str:
    """The run's summary; ``settings`` (``run_settings``) gives its Settings section, else the rows do."""
    s = summarise(rows)
    out = io.StringIO()
    out.write(f"# {title}\n\n")
    if not rows:
        out.write("No finished episodes yet.\n")
        return out.getvalue()
    models = sorted({r["model"] for r in rows})
    out.write(f"Model: {', '.join(models)}; shots: {sorted({r['shots'] for r in rows})}; "
              f"memory: {sorted({r['memory'] for r in rows})}; episodes: {s['episodes']}\n\n")
    if s["privileged"]:
        out.write("**Privileged:** the scripted model reads simulator state a VLM never sees; its "
                  "scores measure the harness, not a policy.\n\n")
    out.write(f"**Overall (unweighted mean of task means): {_f(s['overall'])}**\n\n")
    out.write("Episodes ended by: " + ", ".join(f"{k} {v}" for k, v in s["ended_by"].items()) + ".\n\n")
    out.write("| task | category | episodes | mean score | success rate | mean calls | mean steps |\n")
    out.write("|---|---|---:|---:|---:|---:|---:|\n")
    for name, t in s["tasks"].items():
        out.write(f"| {name} | {t['category']} | {t['episodes']} | {_f(t['mean_score'])} | "
                  f"{_f(t['success_rate'], 2)} | {_f(t['mean_model_calls'])} | {_f(t['mean_steps'])} |\n")
    out.write("\n| category | mean of task means |\n|---|---:|\n")
    for cat, v in s["categories"].items():
        out.write(f"| {cat} | {_f(v)} |\n")
    res = s["resources"]
    est = " (estimated)" if res["tokens_estimated"] else ""
    out.write("\n## Resources\n\n| model calls | tokens in | cached | out | cache hit | API s | episode wall s (sum) |"
              " cost USD |\n|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    out.write(f"| {res['model_calls']} | {res['tokens_in']}{est} | {res['tokens_cached']}{est} | "
              f"{res['tokens_out']} | {_f(res['cache_hit_rate'], 3)}{est} | {_f(res['api_seconds'], 2)} | "
              f"{_f(res['wall_seconds'], 1)} | {_f(res['cost_usd'], 4)} |\n")
    if est:
        out.write("\nEstimated: token counts from the request text and images, and cached tokens as the longest "
                  "prefix each request shares with one sent before it (OpenAI's 1,024-token minimum and "
                  "128-token steps), not provider counters.\n")
    out.write("\n| task | shot | progress score | tokens (M) | KV-cache hit (%) | calls / chunks | API (min) |"
              " wall (min) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n")
    for t in resource_table(rows):
        out.write(f"| {t['task']} | {t['shots']} | {_f(t['score'], 0)} | {_f(t['tokens_m'], 3)}{est} | "
                  f"{_f(t['cache_hit_pct'], 2)}{est} | {_f(t['calls'])} / {_f(t['chunks'])} | "
                  f"{_f(t['api_min'], 2)} | {_f(t['wall_min'], 2)} |\n")
    by_call = hit_rate_by_call(rows)
    out.write(f"\nMean cache hit rate at the first call: {_f(by_call['first_call'], 3)}; over calls six onward: "
              f"{_f(by_call['calls_6_onward'], 3)}.\n")
    out.write(f"\nCache-prefix verification: {res['prefix_checks']} consecutive request pairs checked, "
              f"{res['prefix_breaks']} breaks.\n")
    out.write("\n" + settings_markdown(settings if settings is not None else {"tasks": task_settings(rows)}))
    out.write("\n## Episodes\n\n")
    out.write(episode_table(rows))
    return out.getvalue()


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({**r, "stages": ";".join(r.get("stages", [])),
                    "demonstrations": ";".join(map(str, r.get("demonstrations") or []))})
    atomic_write_text(path, buf.getvalue())


def write_plots(run_dir: Path, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """PNG figures: scores by task and category, cache hit per call index, calls per episode."""
    if not rows:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = summarise(rows)
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), gridspec_kw={"width_ratios": [3, 2]})
    names = list(s["tasks"])
    by_task: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        by_task[r["task"]].append(float(r["score"]))
    spread = [statistics.pstdev(by_task[n]) if len(by_task[n]) > 1 else 0.0 for n in names]
    labels = [f"{n} (n={s['tasks'][n]['episodes']})" for n in names]
    axes[0].bar(labels, [s["tasks"][n]["mean_score"] for n in names], yerr=spread, capsize=4, color="#4C72B0",
                ecolor="#333333")
    axes[0].set_ylim(0, 105)
    axes[0].set_ylabel("mean score (± std over episodes)")
    axes[0].set_title(f"Score by task ({len(rows)} episodes)")
    plt.setp(axes[0].get_xticklabels(), rotation=30, ha="right")
    cats = list(s["categories"])
    axes[1].bar(cats, [s["categories"][c] for c in cats], color="#55A868")
    axes[1].set_ylim(0, 100)
    axes[1].set_title(f"By category (Overall {_f(s['overall'])})")
    fig.tight_layout()
    paths.append(run_dir / "scores.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    by_index: dict[int, list[float]] = defaultdict(list)
    for r in rows:
        for i, h in enumerate(r.get("cache_hit_per_call") or []):
            if h is not None:
                by_index[i].append(h)
    if by_index:
        xs = sorted(by_index)
        axes[0].plot(xs, [_mean(by_index[i]) for i in xs], marker=".", color="#C44E52")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_xlabel("call index within episode")
    axes[0].set_ylabel("cached share of input tokens")
    est = " (estimated)" if s["resources"]["tokens_estimated"] else ""
    axes[0].set_title("Cache hit rate per call" + est)
    labels = [f"{r['task']}/{r['layout']}" for r in rows]
    axes[1].bar(range(len(rows)), [r["model_calls"] for r in rows], color="#8172B2")
    axes[1].set_xticks(range(len(rows)), labels, rotation=45, ha="right", fontsize=7)
    axes[1].set_ylabel("model calls")
    axes[1].set_title("Calls per episode")
    fig.tight_layout()
    paths.append(run_dir / "calls.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def write_reports(run_dir: str | Path, plots: bool = True) -> dict[str, Any]:
    """Rebuild results.json, results.csv, summary.md (and plots) from results.jsonl and settings.json."""
    run_dir = Path(run_dir)
    rows = current_rows(read_jsonl(run_dir / "results.jsonl"))
    summary = summarise(rows)
    settings = run_settings(run_dir, rows)
    atomic_write_json(run_dir / "results.json", {"summary": summary, "settings": settings, "episodes": rows})
    write_csv(run_dir / "results.csv", rows)
    atomic_write_text(run_dir / "summary.md",
                      summary_markdown(rows, title=f"RoboICL run {run_dir.name}", settings=settings))
    if plots:
        write_plots(run_dir, rows)
    return summary


def current_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows of the latest settings fingerprint: a run directory reused with other settings keeps
    its older rows on disk (for the record) but they do not enter the tables."""
    if not rows or "fingerprint" not in rows[-1]:
        return list(rows)
    latest = rows[-1]["fingerprint"]
    return [r for r in rows if r.get("fingerprint") == latest]


def load_results(run_dir: str | Path) -> list[dict[str, Any]]:
    return current_rows(read_jsonl(Path(run_dir) / "results.jsonl"))


def console_summary(rows: Sequence[dict[str, Any]]) -> str:
    """A short plain-text table for the terminal."""
    s = summarise(rows)
    lines = [f"{'task':<22} {'layout':>6} {'score':>6} {'calls':>6} {'tokens':>9} {'wall s':>7}"]
    for r in sorted(rows, key=lambda r: (r["task"], r["layout"])):
        lines.append(f"{r['task']:<22} {r['layout']:>6} {r['score']:>6.1f} {r['model_calls']:>6} "
                     f"{r['tokens_in']:>9} {r['wall_seconds']:>7.1f}")
    for name, t in s["tasks"].items():
        lines.append(f"task mean {name}: {_f(t['mean_score'])} (success rate {_f(t['success_rate'], 2)})")
    lines.append(f"Overall (mean of task means): {_f(s['overall'])}")
    lines.append("ended by: " + ", ".join(f"{k} {v}" for k, v in s["ended_by"].items()))
    est = " (estimated)" if s["resources"]["tokens_estimated"] else ""
    cost = s["resources"]["cost_usd"]
    lines.append(f"model calls {s['resources']['model_calls']}, tokens in {s['resources']['tokens_in']}{est}, "
                 f"episode wall {s['resources']['wall_seconds']:.1f} s (summed)" + (f", cost ${cost:.4f}" if cost else ""))
    if s["privileged"]:
        lines.append("note: model=scripted is privileged (reads simulator state); it tests the harness.")
    return "\n".join(lines)


def dumps(data: Any) -> str:
    return json.dumps(data, indent=2)
