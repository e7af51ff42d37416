"""Two run directories side by side: the settings each resolved, their summaries, and each episode
both ran (same task, layout and seed) with overlaid score, end-effector, token and cost curves and
the two videos.

``write_compare(RUN_A, RUN_B)`` writes both runs' viewers and ``RUN_A/compare.html`` (or ``out``);
the page links each episode page and video by a path relative to itself, so it opens from disk.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from markupsafe import Markup

from ..artifacts import atomic_write_text, read_jsonl
from ..report import run_settings, summarise
from ..sweep import SETTING_COLUMNS, resolved_value
from .charts import _usage
from .pages import _render, write_report
from .plots import Series, line_chart
from .read import EpisodeView, check_run_dir, load_episode, measured

#: The two runs' colours on every overlaid chart (A, B).
RUN_COLORS = ("#3572b0", "#d1495b")
#: Run-level settings shown in the settings table (settings.json keys).
RUN_SETTINGS = ("embodiment", "model", "memory", "gate", "seed", "layouts", "task_names")


@dataclass
class _Pair:
    """One episode both runs ran (or only one did)."""

    title: str
    rows: list[tuple[str, str, str, bool]]
    """(metric, A, B, differs)."""
    charts: list[Markup]
    links: list[tuple[str | None, str | None, str | None]]
    """Per run: (episode page, video, its poster image), relative to the compare page."""


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:,.4f}" if 0 < abs(v) < 1 else f"{v:,.1f}"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v) or "–"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _settings(run: Path, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    s = run_settings(run, rows)
    out = {k: s.get(k, rows[0].get(k) if rows else None) for k in RUN_SETTINGS}
    out.update({head: resolved_value(s["tasks"], key) for head, key in SETTING_COLUMNS})
    return out


def _pair_key(row: dict[str, Any]) -> tuple[Any, ...]:
    return (row.get("task"), row.get("layout"), row.get("seed"))


def _cumulative(view: EpisodeView, key: str) -> list[tuple[float, float]]:
    out, total = [], 0.0
    for c in view.calls:
        v = _usage(c)[key] if c.reply is not None else None
        if v is not None:
            total += v
            out.append((float(c.index), total))
    return out


def _pair_charts(views: Sequence[EpisodeView | None], names: Sequence[str], slug: str) -> list[Markup]:
    def series(fn: Any, dashed: bool = False) -> list[Series]:
        return [Series(n, fn(v), RUN_COLORS[i], "dashed" if dashed and i else "solid")
                for i, (v, n) in enumerate(zip(views, names)) if v is not None]

    def score(v: EpisodeView) -> list[tuple[float, float]]:
        return [(float(p.get("step", 0)), float(p.get("score", 0))) for p in v.progress]

    def ee(v: EpisodeView, i: int) -> list[tuple[float, float]]:
        arm = v.arms[0]
        return [(float(m.step), m.pose[i]) for m in measured(v).get(arm, []) if m.pose]

    def path(v: EpisodeView) -> list[tuple[float, float]]:
        return [(m.pose[0], m.pose[1]) for m in measured(v).get(v.arms[0], []) if m.pose]

    charts = [line_chart("privileged score", series(score), chart_id=f"cmp-score-{slug}", ylim=(0, 100), w=360)]
    for i, axis in enumerate("xyz"):
        charts.append(line_chart(f"end effector {axis}, measured (m)", series(lambda v, i=i: ee(v, i)),
                                 chart_id=f"cmp-ee-{axis}-{slug}", w=300))
    charts.append(line_chart("path, top view (x–y, m)", series(path), chart_id=f"cmp-path-{slug}", xlabel="x",
                             equal=True, w=300))
    charts.append(line_chart("tokens in, cumulative", series(lambda v: _cumulative(v, "input_tokens")),
                             chart_id=f"cmp-tokens-{slug}", xlabel="call", w=360, from_zero=True))
    if any(v is not None and _cumulative(v, "cost_usd") for v in views):
        charts.append(line_chart("cost, cumulative (USD)", series(lambda v: _cumulative(v, "cost_usd")),
                                 chart_id=f"cmp-cost-{slug}", xlabel="call", w=360, from_zero=True))
    return [Markup(c) for c in charts]


#: The runs' summary rows: (label, key of ``report.summarise`` or of its resources).
SUMMARY_METRICS = (("episodes", "episodes"), ("Overall", "overall"), ("model calls", "model_calls"),
                   ("tokens in", "tokens_in"), ("cache hit", "cache_hit_rate"), ("cost USD", "cost_usd"),
                   ("wall s", "wall_seconds"))
#: Each paired episode's rows: (label, results row key).
EPISODE_METRICS = (("score", "score"), ("success", "success"), ("stages", "stages"), ("steps", "steps"),
                   ("ended by", "ended_by"), ("model calls", "model_calls"), ("rejected calls", "rejected_calls"),
                   ("safety holds", "safety_holds"), ("tokens in", "tokens_in"), ("cache hit", "cache_hit_rate"),
                   ("tokens out", "tokens_out"), ("cost USD", "cost_usd"), ("API s", "api_seconds"),
                   ("wall s", "wall_seconds"))


def compare_html(run_a: Path, run_b: Path, out: Path) -> str:
    runs = (run_a, run_b)
    rows = [read_jsonl(r / "results.jsonl") for r in runs]
    names = [r.resolve().name for r in runs]
    if names[0] == names[1]:
        names = [f"A: {names[0]}", f"B: {names[1]}"]
    settings = [_settings(r, rs) for r, rs in zip(runs, rows)]
    keys = list(dict.fromkeys([*settings[0], *settings[1]]))
    setting_rows = [(k, _fmt(settings[0].get(k)), _fmt(settings[1].get(k)),
                     _fmt(settings[0].get(k)) != _fmt(settings[1].get(k))) for k in keys]
    sums = [summarise(rs) for rs in rows]
    summary_rows = []
    for label, key in SUMMARY_METRICS:
        a, b = (_fmt(s[key] if key in ("episodes", "overall") else s["resources"][key]) for s in sums)
        summary_rows.append((label, a, b, a != b))
    by_pair = [{_pair_key(r): r for r in rs} for rs in rows]
    pairs = []
    here = out.parent.resolve()
    for n, pk in enumerate(dict.fromkeys([*by_pair[0], *by_pair[1]])):
        found = [bp.get(pk) for bp in by_pair]
        views = [load_episode(run, r["key"], r) if r is not None and (run / "episodes" / r["key"]).is_dir() else None
                 for run, r in zip(runs, found)]
        metric_rows = []
        for label, key in EPISODE_METRICS:
            a, b = (_fmt(r.get(key)) if r is not None else "–" for r in found)
            metric_rows.append((label, a, b, a != b))
        links: list[tuple[str | None, str | None, str | None]] = []
        for run, v in zip(runs, views):
            if v is None:
                links.append((None, None, None))
                continue
            page = os.path.relpath((v.dir / "viewer.html").resolve(), here)
            first = next((c.request.live[0].sha256 for c in v.calls if c.request is not None and c.request.live
                          and c.request.live[0].kind == "obs"), None)
            poster = os.path.relpath((run / "blobs" / f"{first}.jpg").resolve(), here) if first else None
            links.append((page, os.path.relpath((v.dir / "video.mp4").resolve(), here) if v.has_video else None,
                          poster))
        task, layout, seed = pk
        pairs.append(_Pair(f"{task} · layout {layout} · seed {seed}", metric_rows,
                           _pair_charts(views, names, f"e{n}"), links))
    return _render("compare.html.j2", title=f"RoboICL compare: {names[0]} vs {names[1]}", names=names,
                   colors=RUN_COLORS, paths=[str(r) for r in runs], settings=setting_rows,
                   summary=summary_rows, pairs=pairs,
                   index=[os.path.relpath((r / "viewer.html").resolve(), here) for r in runs])


def write_compare(run_a: str | os.PathLike[str], run_b: str | os.PathLike[str],
                  out: str | os.PathLike[str] | None = None) -> Path:
    """Write both runs' viewers and the compare page (default ``RUN_A/compare.html``); returns its path."""
    a, b = check_run_dir(run_a), check_run_dir(run_b)
    for run in (a, b):
        write_report(run)
    page = Path(out) if out is not None else a / "compare.html"
    atomic_write_text(page, compare_html(a, b, page))
    return page
