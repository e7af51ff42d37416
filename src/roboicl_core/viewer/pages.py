"""The HTML pages (run index and one page per episode) and writing them next to the run's files.

The markup is in Jinja2 templates (package data in ``viewer/templates``: a base layout the run index
and the episode page extend, and macros for the repeated pieces); this module prepares what they
show. The stylesheet and script (``viewer/static``) are inlined into every page so it opens from disk.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.resources import files as _files
from pathlib import Path
from typing import Any

import jinja2
from jinja2.ext import Extension
from markupsafe import Markup

from ..artifacts import atomic_write_text, read_jsonl
from ..report import summarise
from .charts import arm_charts, call_timelines
from .plots import act_plot, interval_chart, score_strip
from .read import (
    KIND_LABELS,
    PAGE,
    CallView,
    EpisodeView,
    Item,
    RequestContext,
    _read_json,
    call_flags,
    check_run_dir,
    episode_keys,
    esc,
    inside_run,
    load_episode,
    video_frame_steps,
)

#: The pages' stylesheet and script (package data, inlined into every page so it opens from disk).
CSS = _files(__package__).joinpath("static/viewer.css").read_text(encoding="utf-8")
# Marks each image once it loaded (or failed), for the reader and for the headless-browser test, and
# opens a clicked image full size; registered before any image so no load event is missed.
SCRIPT = _files(__package__).joinpath("static/viewer.js").read_text(encoding="utf-8")

FINISHED_MARK = '<meta name="roboicl-episode" content="finished">'
"""In an episode page's head once it was built with the episode's result row."""

BLOBS = "../../blobs/"
"""Where an episode page finds the run's images."""

# --------------------------------------------------------------------------------------------------
# Templates
# --------------------------------------------------------------------------------------------------

_TAG = re.compile(r"(\{%.*?%\}|\{\{.*?\}\}|\{#.*?#\})", re.S)
_LINE_BREAK = re.compile(r"[ \t]*\n[ \t]*")


class _JoinLines(Extension):
    """A line break in a template's text, with the spaces around it, is not output: templates are
    laid out on lines and the pages stay one line. (Each break becomes a comment, so an error still
    names the template's own line; breaks inside tags are Jinja's whitespace.)"""

    def preprocess(self, source: str, name: str | None, filename: str | None = None) -> str:
        parts = _TAG.split(source)
        parts[::2] = [_LINE_BREAK.sub("{#\n#}", text) for text in parts[::2]]
        return "".join(parts)


def _escape(value: Any) -> Any:
    """Every ``{{ }}`` value escaped as ``html.escape`` does (``&quot;``, ``&#x27;``, as the pages
    always had; Jinja's own escaping writes ``&#34;``, ``&#39;``); markup (macros, SVG) unchanged.
    Constant expressions skip it (Jinja escapes them at compile time): write no quote in one."""
    return value if hasattr(value, "__html__") else Markup(esc(str(value)))


def _n(v: Any, digits: int = 1) -> str:
    """The ``num`` filter: an int with thousands separators, a float with ``digits`` decimals too."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.{digits}f}"
    return str(v)


def _pct(v: Any) -> str:
    """The ``pct`` filter: a fraction as a percentage."""
    return "–" if v is None else f"{100 * float(v):.1f}%"


_ENV = jinja2.Environment(loader=jinja2.PackageLoader("roboicl_core.viewer", "templates"), autoescape=True,
                          undefined=jinja2.StrictUndefined, finalize=_escape, extensions=[_JoinLines])
_ENV.filters.update(num=_n, pct=_pct, kind_label=lambda kind: KIND_LABELS.get(kind, kind))
_ENV.globals.update(CSS=Markup(CSS), SCRIPT=Markup(SCRIPT), FINISHED_MARK=Markup(FINISHED_MARK), PAGE=PAGE,
                    BLOBS=BLOBS)


def _render(template: str, **context: Any) -> str:
    return _ENV.get_template(template).render(**context)


# --------------------------------------------------------------------------------------------------
# What the pages show
# --------------------------------------------------------------------------------------------------


def _split_current(items: Sequence[Item]) -> tuple[list[Item], Item | None, list[Item]]:
    """(memory before the current observation, the current observation, what follows it)."""
    for i, it in enumerate(items):
        if it.current:
            return list(items[:i]), it, list(items[i + 1:])
    return list(items), None, []


def _train_summary(items: Sequence[Item]) -> str:
    images = sum(1 for i in items if i.kind == "obs")
    demos = sum(1 for i in items if i.kind == "demo_end") or (1 if images else 0)
    blocks = sum(1 for i in items if i.kind == "exchange")
    return f"{demos} demonstration(s), {blocks} blocks, {images} images"


def _short(v: Any, limit: int = 160) -> str:
    s = v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))
    return s if len(s) <= limit else s[: limit - 1] + "…"


def _score_text(p: dict[str, Any] | None) -> str:
    if p is None:
        return "–"
    stages = ", ".join(p.get("stages") or []) or "no stage"
    return f"{float(p.get('score', 0)):g} ({stages})"


@dataclass
class _Receipt:
    """One receipt's rows as its card lists them (macros ``receipt``); ``None``: the row is not shown."""

    kind: str
    rejection: str | None = None
    detail: str = ""
    span: tuple[Any, Any] | None = None
    """The executed step interval [start, end)."""
    hold: str | None = None
    """A safety hold's reason."""
    executed: str | None = None
    """Executed steps; the row also shows the predicted and dispatched ones and the prediction rows."""
    predicted: str = ""
    dispatched: str = ""
    rows: tuple[Any, Any] | None = None
    """The prediction rows executed (inclusive)."""
    discarded: str | None = None
    events: list[tuple[str, str]] | None = None
    """Guard events as (type, the other fields); empty shows "none"."""
    tracking: list[tuple[str, float, float]] | None = None
    """(arm, position error in mm, orientation error in degrees)."""
    reused: str | None = None


def _receipt(kind: str, r: dict[str, Any]) -> _Receipt:
    def v(name: str) -> str:
        return str(r.get(name, "–"))

    out = _Receipt(kind)
    if r.get("error") or kind in ("invalid", "no_call"):
        out.rejection = str(r.get("error", ""))
        out.detail = str(r["detail"]) if r.get("detail") else ""
    iv = r.get("executed_step_interval")
    out.span = (iv[0], iv[1]) if isinstance(iv, list) and len(iv) == 2 else None
    if r.get("type") == "local_safety_hold_result" or kind == "safety_hold":
        out.hold = v("reason")
    if out.span and "predicted_steps" in r:
        out.executed, out.predicted, out.dispatched = v("executed_steps"), v("predicted_steps"), v("dispatched_steps")
        idx = r.get("executed_prediction_indices_inclusive")
        out.rows = (idx[0], idx[1]) if idx else None
        if r.get("unexecuted_steps"):
            out.discarded = v("unexecuted_steps")
    events = [e for e in r.get("controller_events") or [] if isinstance(e, dict)]
    if events:
        out.events = [(str(e.get("type", "event")), ", ".join(f"{k}={_short(v)}" for k, v in e.items() if k != "type"))
                      for e in events]
    elif r.get("controller_events") is not None:
        out.events = []
    tracking = r.get("latest_tracking") or {}
    if isinstance(tracking, dict) and tracking:
        out.tracking = [(arm, 1000 * float(t.get("position_error_m", 0)),
                         math.degrees(float(t.get("orientation_error_rad", 0))))
                        for arm, t in tracking.items() if isinstance(t, dict)]
    if r.get("reused_steps"):
        out.reused = _short(r["reused_steps"])
    return out


@dataclass
class _Card:
    """One model call's card (call.html ``call_card``)."""

    index: int
    kind: str
    request: RequestContext | None
    changes: Any
    """``request_diff.RequestDiff`` against the previous call's request (``None`` for the first)."""
    note: str
    arguments_error: str
    score_before: str
    score_after: str | None
    """Shown where the call changed the score."""
    approx: str
    """"≈" where the provider's token counts are estimates."""
    tokens_in: Any
    cached: Any
    hit_rate: Any
    tokens_out: Any
    latency: float | None
    same_train: bool
    """The request's TRAIN is the one shown above the calls."""
    train_summary: str
    memory_shown: dict[str, Any] | None
    """How many interactions memory holds and shows, where it holds any."""
    memory: list[Item]
    current: Item | None
    tail: list[Item]
    """Proposals from the current observation that executed nothing."""
    plot: Markup | None
    reply_error: str | None
    """Why the reply holds no act call."""
    receipts: list[_Receipt]
    reasoning: list[str]
    raw: str
    """The act matrix and receipts as JSON."""
    files: list[tuple[str, str]]
    """(href, name) of the request and reply files."""
    filter: _Filter


def _card(call: CallView, view: EpisodeView, train_ref: tuple[str, ...] | None, flt: _Filter) -> _Card:
    req, reply = call.request, call.reply or {}
    usage = reply.get("usage") or {}
    before, after = call.score_before, call.score_after
    changed = after is not None and before is not None and after.get("score") != before.get("score")
    if req is not None:
        meta = req.meta
        memory, current, tail = _split_current(req.live)
        shown = ({"shown": len(meta.get("shown") or []), "interactions": meta.get("interactions", 0),
                  "selector": str(meta.get("selector", "")), "gaps": meta.get("gaps", 0)}
                 if meta.get("interactions") else None)
    else:
        memory, current, tail, shown = [], None, [], None
    executed = None
    for kind, r in call.receipts:
        idx = r.get("executed_prediction_indices_inclusive")
        if kind == "execution" and idx and r.get("executed_steps"):
            executed = (int(idx[0]), int(idx[1]))
    raw = {"actions": call.actions, "receipts": [{"kind": k, "receipt": r} for k, r in call.receipts]}
    return _Card(
        call.index, call.kind, req, call.changes, call.note, call.arguments_error,
        score_before=_score_text(before), score_after=_score_text(after) if changed else None,
        approx="≈" if usage.get("estimated") else "", tokens_in=usage.get("input_tokens"),
        cached=usage.get("cached_input_tokens"), hit_rate=usage.get("cache_hit_rate"),
        tokens_out=usage.get("output_tokens"),
        latency=float(usage["latency_s"]) if usage.get("latency_s") is not None else None,
        same_train=req is not None and train_ref is not None and req.train_signature == train_ref,
        train_summary=_train_summary(req.train) if req is not None else "", memory_shown=shown,
        memory=memory, current=current, tail=tail,
        plot=Markup(act_plot(call.actions, view.arms, executed, view.bounds)) if call.actions else None,
        reply_error=(reply.get("error") or "no act call") if reply and reply.get("call") is None else None,
        receipts=[_receipt(k, r) for k, r in call.receipts],
        reasoning=[str(x) for x in ((reply.get("call") or {}).get("reasoning")) or []],
        raw=json.dumps(raw, indent=1),
        files=[(f"{d}/{call.index:04d}.json", name)
               for d, name, there in (("requests", "request (stored as a delta)" if call.request_is_delta else "request", req),
                                      ("replies", "reply", call.reply)) if there],
        filter=flt)


@dataclass
class _Filter:
    """What the calls filter and the video seek read from a call's table row and card (``data-*``)."""

    group: str
    """executed, refused, hold or pending."""
    gated: bool
    """A gate judged the plan (and perhaps reused it)."""
    arms: str
    """The arms its executed rows moved, space-separated."""
    frame: int | None
    """The video frame of the observation the call answered (``None``: not in the video)."""


def _filter(c: CallView, view: EpisodeView, frames: Sequence[int]) -> _Filter:
    flags = call_flags(c, view.arms)
    step = c.request.step if c.request is not None else None
    frame = frames.index(step) if step is not None and step in frames and view.has_video else None
    return _Filter(flags["group"], bool(flags["gated"]), " ".join(flags["arms"]), frame)


@dataclass
class _CallRow:
    """One line of the calls table."""

    index: int
    step: Any
    kind: str
    rows: str
    """Executed of predicted rows."""
    score: float | None
    tokens_in: Any
    hit_rate: Any
    note: str
    latency: Any
    filter: _Filter


def _call_row(c: CallView, flt: _Filter) -> _CallRow:
    usage = (c.reply or {}).get("usage") or {}
    executed = next((r for k, r in c.receipts if k == "execution"), None)
    return _CallRow(
        c.index, c.request.step if c.request else "–", c.kind,
        f"{executed.get('executed_steps', 0)}/{executed.get('predicted_steps', '?')}" if executed else "0",
        float(c.score_before["score"]) if c.score_before else None, usage.get("input_tokens"),
        usage.get("cache_hit_rate"), c.note or (c.reply or {}).get("error") or c.arguments_error or "",
        usage.get("latency_s"), flt)


def episode_html(view: EpisodeView, run_title: str) -> str:
    row = view.row or {}
    first_request = next((c.request for c in view.calls if c.request is not None), None)
    first = next((c.request for c in view.calls if c.request is not None and c.request.train), None)
    train_ref = first.train_signature if first else None
    frames = video_frame_steps(view)
    filters = [_filter(c, view, frames) for c in view.calls]
    groups = sorted({f.group for f in filters}, key=["executed", "refused", "hold", "pending"].index)
    return _render(
        "episode.html.j2", run_title=run_title, key=view.key, row=row, notes=view.notes,
        title=f"{row.get('task', view.key)} · layout {row.get('layout', '?')}" if row else view.key,
        has_video=view.has_video,
        poster=next((c.request.live[0].sha256 or "" for c in view.calls
                     if c.request is not None and c.request.live and c.request.live[0].kind == "obs"), None),
        calls=[_card(c, view, train_ref, f) for c, f in zip(view.calls, filters)],
        call_rows=[_call_row(c, f) for c, f in zip(view.calls, filters)],
        frames=len(frames), groups=groups, any_gated=any(f.gated for f in filters), arms=view.arms,
        arm_charts=[(a.arm, [Markup(p) for p in a.pose], Markup(a.joints) if a.joints else None)
                    for a in arm_charts(view) if a.pose or a.joints],
        timelines=[Markup(t) for t in call_timelines(view)],
        score_strip=Markup(score_strip(view, row.get("step_limit"))),
        instructions=first_request.instructions if first_request is not None else "",
        train=first.train if first is not None else None,
        train_summary=_train_summary(first.train) if first is not None else "")


def index_html(run_dir: Path, rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> str:
    prov = _read_json(run_dir / "provenance.json") or {}
    sub = []
    if rows:
        sub.append("model " + ", ".join(sorted({str(r.get("model")) for r in rows})))
        shots: set[Any] = {r.get("shots") for r in rows}  # ints from results.jsonl
        sub.append("shots " + ", ".join(str(v) for v in sorted(shots)))
        sub.append("memory " + ", ".join(sorted({str(r.get("memory")) for r in rows})))
    if prov.get("git_revision"):
        sub.append(f"git {prov['git_revision'][:10]}" + (" (dirty)" if prov.get("git_dirty") else ""))
    if prov.get("created_unix"):
        sub.append(time.strftime("%Y-%m-%d %H:%M", time.localtime(prov["created_unix"])))
    by_key = {r.get("key"): r for r in rows}
    return _render(
        "index.html.j2", title=f"RoboICL run {run_dir.resolve().name}", subtitle=" · ".join(sub), s=summarise(rows),
        plots=[p for p in ("scores.png", "calls.png") if (run_dir / p).exists()],
        episodes=[(key, by_key.get(key), (run_dir / "episodes" / key / "video.mp4").exists()) for key in keys])


def sweep_charts(rows: Sequence[dict[str, Any]]) -> list[Markup]:
    """One chart per task over the sweep's jobs: mean score (t interval) and success rate (Wilson
    interval), both in percent with 95 % intervals (``sweep.task_intervals``)."""
    labels = [", ".join(f"{k}={v}" for k, v in r["knobs"].items()) or r["job"] for r in rows]
    tasks = sorted({t for r in rows for t in r.get("task_intervals") or {}})
    charts = []
    for n, task in enumerate(tasks):
        stats = [(r.get("task_intervals") or {}).get(task) for r in rows]
        score = [(s["mean_score"], *(s["score_ci95"] or (None, None))) if s else None for s in stats]
        success = [(100 * s["success_rate"], 100 * s["success_ci95"][0], 100 * s["success_ci95"][1]) if s else None
                   for s in stats]
        episodes = sorted({s["episodes"] for s in stats if s})
        charts.append(Markup(interval_chart(
            f"{task} (n = {'/'.join(map(str, episodes))} episodes per point)", labels,
            [("mean score, t interval", "#3572b0", score), ("success %, Wilson interval", "#3b9b5a", success)],
            chart_id=f"sweep-task-{n}")))
    return charts


def sweep_html(rows: Sequence[dict[str, Any]], links: dict[str, str], head: Sequence[str],
               cells: Sequence[Sequence[str]]) -> str:
    """The sweep page (``sweep.comparison_html``): per-task interval charts, then the comparison table."""
    return _render("sweep.html.j2", head=head, rows=list(zip(rows, cells)), links=links, charts=sweep_charts(rows))


# --------------------------------------------------------------------------------------------------
# Writing and serving
# --------------------------------------------------------------------------------------------------


def newest_mtime(ep_dir: Path) -> float:
    newest = 0.0
    for sub in (ep_dir, ep_dir / "requests", ep_dir / "replies"):
        try:
            newest = max([newest, sub.stat().st_mtime, *(e.stat().st_mtime for e in os.scandir(sub))])
        except OSError:
            continue
    return newest


def write_episode_page(run_dir: str | os.PathLike[str], key: str, row: dict[str, Any] | None = None,
                       force: bool = False) -> Path:
    """Write ``episodes/<key>/viewer.html`` unless it is newer than every file of the episode and
    already holds the result row (if there is one): a long run's index stays cheap to refresh."""
    run_dir = Path(run_dir)
    page = run_dir / "episodes" / key / PAGE
    if not force and page.exists() and page.stat().st_mtime >= newest_mtime(page.parent):
        with open(page, encoding="utf-8", errors="replace") as fh:
            finished = FINISHED_MARK in fh.read(4096)
        if finished or row is None:
            return page
    view = load_episode(run_dir, key, row)
    atomic_write_text(page, episode_html(view, f"RoboICL run {run_dir.resolve().name}"))
    return page


def write_report(run_dir: str | os.PathLike[str], force: bool = False) -> Path:
    """Write the run's ``viewer.html`` and every episode's page; returns the index path."""
    run_dir = check_run_dir(run_dir)
    rows = read_jsonl(run_dir / "results.jsonl")
    keys = episode_keys(run_dir, rows)
    by_key = {r.get("key"): r for r in rows}
    keys = [k for k in keys if not (run_dir / "episodes" / k).exists() or inside_run(run_dir, run_dir / "episodes" / k)]
    for key in keys:  # never written through a link out of the run directory
        if (run_dir / "episodes" / key).is_dir():
            write_episode_page(run_dir, key, by_key.get(key), force=force)
    index = run_dir / PAGE
    atomic_write_text(index, index_html(run_dir, rows, [k for k in keys if (run_dir / "episodes" / k).is_dir()
                                                        or k in by_key]))
    return index
