"""A multirun sweep as one comparison: one row per job, the knobs that differ, scores with spread.

``gather`` reads every job directory of a sweep (``<sweep>/<overrides>/results.jsonl``); rows come in the
order Hydra launched the jobs (``.hydra/hydra.yaml``'s job number), so the first value of each swept
knob, usually the baseline, comes first. ``comparison.md`` and ``comparison.json`` are written when a
sweep ends (``hydra_callbacks``) and by ``report SWEEP_DIR``; ``view SWEEP_DIR`` also writes
``comparison.html``, linking each job's episode pages.

J, B, H, P and the window method are what each job resolved (its ``settings.json`` and rows): one value
when every task ran with it, else one per task. Wall time is the job's: from its ``provenance.json``
(written when its suite starts) to its last ``results.jsonl`` line, not the sum of its episodes' walls
(episodes may run in parallel).

Each job's per-task figures carry 95 % intervals, computed here and nowhere else: the Wilson score
interval for the success rate (``wilson_interval``) and the Student t interval for the mean score
(``mean_interval``, clipped to the score's 0–100 range); with one episode the mean has no interval.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

from .artifacts import atomic_write_json, atomic_write_text, read_jsonl
from .report import run_settings, summarise

#: The comparison's resolved-setting columns (header, key), as each job's ``settings.json`` and rows state them.
SETTING_COLUMNS = (("K", "shots"), ("J", "blocks_per_demo"), ("B", "memory_slots"), ("H", "horizon"),
                   ("P", "plan_rows"), ("windows", "window_method"))


#: The normal quantile of a two-sided 95 % interval.
Z95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % for the default ``z``); (0, 1) with no trials."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Exact at the ends: no success gives 0, all successes 1 (not 1e-17 away from them).
    return (0.0 if successes == 0 else max(0.0, centre - half)), (1.0 if successes == n else min(1.0, centre + half))


def mean_interval(values: list[float], level: float = 0.95,
                  bounds: tuple[float, float] = (0.0, 100.0)) -> tuple[float, float] | None:
    """The Student t interval of the mean of ``values`` (sample standard deviation, n - 1 degrees of
    freedom), clipped to ``bounds``; ``None`` for fewer than two values."""
    n = len(values)
    if n < 2:
        return None
    # scipy comes with robosuite (a core dependency); imported only where a sweep is summarised.
    from scipy.stats import t  # type: ignore[import-untyped, unused-ignore]

    mean = statistics.fmean(values)
    half = float(t.ppf(0.5 + level / 2, n - 1)) * statistics.stdev(values) / math.sqrt(n)
    return max(bounds[0], mean - half), min(bounds[1], mean + half)


def task_intervals(episodes: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task: episodes, mean score with its t interval, success rate with its Wilson interval."""
    by_task: dict[str, list[dict[str, Any]]] = {}
    for e in episodes:
        by_task.setdefault(str(e["task"]), []).append(e)
    out = {}
    for task, rows in sorted(by_task.items()):
        scores = [float(r["score"]) for r in rows]
        wins = sum(1 for r in rows if r["success"])
        ci = mean_interval(scores)
        out[task] = {"episodes": len(rows), "mean_score": statistics.fmean(scores),
                     "score_ci95": list(ci) if ci is not None else None,
                     "success_rate": wins / len(rows), "success_ci95": list(wilson_interval(wins, len(rows)))}
    return out


def is_sweep(path: str | Path) -> bool:
    path = Path(path)
    return path.is_dir() and not (path / "results.jsonl").exists() and any(path.glob("*/results.jsonl"))


def _job_meta(job: Path) -> tuple[int, list[str]]:
    import yaml

    number, overrides = 1 << 30, []
    try:
        number = int(yaml.safe_load((job / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]["num"])
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        pass
    try:
        overrides = [str(o) for o in yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text()) or []]
    except (OSError, yaml.YAMLError):
        pass
    return number, overrides


def _wall(job: Path) -> float | None:
    try:
        return (job / "results.jsonl").stat().st_mtime - (job / "provenance.json").stat().st_mtime
    except OSError:
        return None


def gather(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One summary row per job directory, in launch order."""
    sweep_dir = Path(sweep_dir)
    found = []
    for results in sweep_dir.glob("*/results.jsonl"):
        episodes = read_jsonl(results)
        if episodes:
            found.append((*_job_meta(results.parent), results.parent.name, results.parent, episodes))
    found.sort(key=lambda x: (x[0], x[2]))
    given = [dict(o.lstrip("+~").partition("=")[::2] for o in overrides) for _, overrides, *_rest in found]
    keys = sorted({k for g in given for k in g})
    differ = [k for k in keys if len({g.get(k, "(default)") for g in given}) > 1]
    rows = []
    for (_, _overrides, name, job, episodes), job_given in zip(found, given):
        s = summarise(episodes)
        first = episodes[0]
        tasks = run_settings(job, episodes)["tasks"]
        scores = [float(e["score"]) for e in episodes]
        costs = [e.get("cost_usd") for e in episodes]
        res = s["resources"]
        rows.append({
            "job": name,
            "knobs": {k: job_given.get(k, "(default)") for k in differ},
            **{key: resolved_value(tasks, key) for _, key in SETTING_COLUMNS},
            "memory": first["memory"],
            "gate": first["gate"],
            "model": first["model"],
            "episodes": s["episodes"],
            "overall": s["overall"],
            "score_std": statistics.pstdev(scores) if len(scores) > 1 else 0.0,
            "success_rate": sum(1 for e in episodes if e["success"]) / len(episodes),
            "tasks": {k: v["mean_score"] for k, v in s["tasks"].items()},
            "task_intervals": task_intervals(episodes),
            "model_calls": res["model_calls"],
            "tokens_in": res["tokens_in"],
            "tokens_cached": res["tokens_cached"],
            "cached_share": res["cache_hit_rate"],
            "tokens_estimated": res["tokens_estimated"],
            "cost_usd": sum(costs) if costs and all(c is not None for c in costs) else None,
            "wall_seconds": res["wall_seconds"],
            "job_wall_seconds": _wall(job),
        })
    return rows


def resolved_value(tasks: dict[str, dict[str, Any]], key: str) -> Any:
    """One task-independent value, or ``{task: value}`` where the job's tasks resolved it differently."""
    values = {name: t.get(key) for name, t in tasks.items()}
    distinct = {repr(v) for v in values.values()}  # values may be lists (demonstrations) or None
    return next(iter(values.values()), None) if len(distinct) <= 1 else values


def _setting_cell(value: Any) -> str:
    if isinstance(value, dict):
        return ", ".join(f"{task} {'-' if v is None else v}" for task, v in value.items())
    return "-" if value is None else str(value)


def _cells(r: dict[str, Any], tasks: list[str]) -> list[str]:
    knobs = ", ".join(f"{k}={v}" for k, v in r["knobs"].items()) or r["job"]
    share = "-" if r["cached_share"] is None else f"{r['cached_share']:.3f}" + (" (est.)" if r["tokens_estimated"] else "")
    return [
        knobs, *(_setting_cell(r.get(k)) for _, k in SETTING_COLUMNS),
        *(str(r[k]) for k in ("memory", "gate", "episodes")),
        "-" if r["overall"] is None else f"{r['overall']:.1f} ± {r['score_std']:.1f}",
        *[f"{r['tasks'][t]:.1f}" if r["tasks"].get(t) is not None else "-" for t in tasks],
        f"{r['success_rate']:.2f}", str(r["model_calls"]), str(r["tokens_in"]), share,
        "-" if r["cost_usd"] is None else f"{r['cost_usd']:.2f}",
        "-" if r["job_wall_seconds"] is None else f"{r['job_wall_seconds']:.1f}",
    ]


def _head(tasks: list[str]) -> list[str]:
    return ["job (knobs that differ)", *(h for h, _ in SETTING_COLUMNS), "memory", "gate", "n", "Overall ± std",
            *tasks, "success", "calls", "tokens in", "cached share", "cost USD", "job wall s"]


def comparison_markdown(rows: list[dict[str, Any]]) -> str:
    tasks = sorted({t for r in rows for t in r["tasks"]})
    head = _head(tasks)
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(_cells(r, tasks)) + " |" for r in rows]
    note = ("\nK, J, B, H, P and windows are the settings each job ran with (per task where its tasks differ). "
            "Overall is the unweighted mean of task means; ± is the standard deviation of episode scores. "
            "Rows in launch order (the first value of a swept knob first). Job wall time runs from the "
            "job's start to its last finished episode.\n")
    return "# Multirun comparison\n\n" + "\n".join(out) + "\n" + note


def comparison_html(rows: list[dict[str, Any]], links: dict[str, str]) -> str:
    """The sweep page: per-task charts with 95 % intervals, then the comparison table (each job linked)."""
    from .viewer.pages import sweep_html

    return sweep_html(rows, links, _head(sorted({t for r in rows for t in r["tasks"]})),
                      [_cells(r, sorted({t for q in rows for t in q["tasks"]})) for r in rows])


def write_comparison(sweep_dir: str | Path, pages: bool = False) -> list[dict[str, Any]]:
    """``comparison.json`` and ``.md`` (and, with ``pages``, each job's viewer plus ``comparison.html``)."""
    sweep_dir = Path(sweep_dir)
    rows = gather(sweep_dir)
    atomic_write_json(sweep_dir / "comparison.json", rows)
    atomic_write_text(sweep_dir / "comparison.md", comparison_markdown(rows))
    if pages:
        from .viewer import write_report

        links = {}
        for r in rows:
            index = write_report(sweep_dir / r["job"])
            links[r["job"]] = str(Path(index).resolve().relative_to(sweep_dir.resolve()))
        atomic_write_text(sweep_dir / "comparison.html", comparison_html(rows, links))
    return rows


__all__ = ["Z95", "comparison_html", "comparison_markdown", "gather", "is_sweep", "mean_interval", "resolved_value",
           "task_intervals", "wilson_interval", "write_comparison"]
