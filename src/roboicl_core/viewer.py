"""Episode viewer: static HTML pages over a run directory, built from its files alone.

``write_report(run_dir)`` writes ``viewer.html`` at the run root (summary, plots, episode table) and
one ``episodes/<key>/viewer.html`` per episode: a timeline of model calls, each with the images its
request carried (TRAIN, retained LIVE anchors, gaps, the current observation), the ``act`` matrix as
small plots, the execution note, the receipt, the privileged score reached so far, and the call's
tokens. Pages reference images, plots and the MP4 by relative path, so they open from disk; inline
CSS and a few lines of script, nothing fetched from the network. ``serve`` puts the same pages on
127.0.0.1 and rebuilds a page when its episode has new files (watching a run in progress).

Reads files only: no simulator, provider or plotting imports.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import os
import re
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import partial
from http import HTTPStatus
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from . import request_diff
from .artifacts import atomic_write_text, read_jsonl
from .grammar import END_OF_REFERENCE
from .report import summarise

PAGE = "viewer.html"
ARM_COLUMNS = ("dx", "dy", "dz", "rx", "ry", "rz", "gripper")
KIND_LABELS = {
    "execution": "executed", "invalid": "invalid act", "no_call": "no act call",
    "safety_hold": "safety hold", "vetoed": "vetoed", "rejected": "guard rejected", "no_receipt": "pending",
}

esc = partial(html.escape, quote=True)


# --------------------------------------------------------------------------------------------------
# Reading a run directory
# --------------------------------------------------------------------------------------------------


@dataclass
class Item:
    """One thing a request showed, in order: an observation, an executed/rejected exchange, a gap,
    a notice, or the boundary between two TRAIN demonstrations."""

    kind: str  # "obs" | "exchange" | "gap" | "notice" | "demo_end"
    step: int | None = None
    sha256: str | None = None
    width: int | None = None
    height: int | None = None
    interval: tuple[int, int] | None = None
    executed_steps: int | None = None
    label: str = ""
    detail: str = ""
    current: bool = False
    state: dict[str, Any] | None = None  # an observation's robot_state, as the model read it


@dataclass
class RequestContext:
    """What one request carried, split at the end of the fixed TRAIN reference."""

    step: int
    horizon: int
    image_count: int
    train: list[Item]
    live: list[Item]
    meta: dict[str, Any]
    instructions: str
    action_dim: int | None

    @property
    def train_signature(self) -> tuple[str, ...]:
        return tuple(i.sha256 or "" for i in self.train if i.kind == "obs")


@dataclass
class CallView:
    index: int
    request: RequestContext | None
    reply: dict[str, Any] | None
    receipts: list[tuple[str, dict[str, Any]]]
    actions: list[list[float]] | None = None
    note: str = ""
    arguments_error: str = ""
    score_before: dict[str, Any] | None = None
    score_after: dict[str, Any] | None = None
    changes: Any = None
    """``request_diff.RequestDiff`` against the previous call's request (``None`` for the first)."""

    @property
    def kind(self) -> str:
        kinds = [k for k, _ in self.receipts]
        if "safety_hold" in kinds:
            return "safety_hold"
        if not kinds:
            return "no_receipt"
        kind, receipt = self.receipts[0]
        if kind == "execution" and not receipt.get("executed_steps"):
            return "vetoed" if any(e.get("type") == "action_vetoed"
                                   for e in receipt.get("controller_events") or []) else "rejected"
        return kind


@dataclass
class EpisodeView:
    key: str
    dir: Path
    row: dict[str, Any] | None
    calls: list[CallView]
    progress: list[dict[str, Any]]
    arms: list[str]
    bounds: tuple[float, float] | None
    spec: dict[str, Any] | None = None
    """The episode's ``spec.json`` (arms, row layout, bounds, cameras, state keys)."""
    has_video: bool = False
    notes: list[str] = field(default_factory=list)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _loads(text: str) -> Any:
    try:
        return json.loads(text)
    except (TypeError, json.JSONDecodeError):
        return None


def parse_request(data: dict[str, Any]) -> RequestContext:
    """Split a stored request into TRAIN and LIVE items in the order the model saw them."""
    train: list[Item] = []
    live: list[Item] = []
    target = live
    # A request without the END marker has no TRAIN part (zero-shot): everything is LIVE.
    has_train = any(
        p.get("type") == "text" and p.get("text") == END_OF_REFERENCE
        for m in data.get("messages", []) for p in m.get("parts", ())
    )
    if has_train:
        target = train
    pending_obs: dict[str, Any] | None = None
    for message in data.get("messages", []):
        mtype = message.get("type")
        if mtype == "tool_call":  # shown through the receipt that answers it
            continue
        if mtype == "tool_result":
            receipt = _loads(message.get("output", "")) or {}
            target.append(_exchange_item(receipt))
            continue
        for part in message.get("parts", ()):
            ptype = part.get("type")
            if ptype == "image":
                obs = pending_obs or {}
                target.append(Item("obs", step=obs.get("observation_step"), sha256=part.get("sha256"),
                                   width=part.get("width"), height=part.get("height"),
                                   label=obs.get("source") or ("TRAIN" if target is train else "LIVE"),
                                   state=obs.get("robot_state")))
                if obs.get("end_of_example"):
                    target.append(Item("demo_end"))
                pending_obs = None
                continue
            text = part.get("text", "") if ptype == "text" else ""
            if text == END_OF_REFERENCE:
                target = live
            elif text.startswith("<TRAJECTORY_GAP>"):
                target.append(_gap_item(text))
            elif text.startswith("{"):
                body = _loads(text)
                if not isinstance(body, dict) or "head_camera_calibration" in body:
                    continue
                if "observation_step" in body and "robot_state" in body:
                    pending_obs = body
                elif body.get("error") or body.get("type"):
                    target.append(Item("notice", step=body.get("observation_step"),
                                       label=str(body.get("error") or body.get("type")),
                                       detail=str(body.get("reason") or body.get("detail") or "")))
    step = int(data.get("step", 0))
    for item in reversed(live):
        if item.kind == "obs":
            item.current = item.step == step
            break
    return RequestContext(
        step=step, horizon=int(data.get("horizon", 0)), image_count=int(data.get("image_count", 0)),
        train=train, live=live, meta=data.get("meta") or {},
        instructions=data.get("instructions", ""), action_dim=_action_dim(data.get("tool") or {}),
    )


def _exchange_item(receipt: dict[str, Any]) -> Item:
    interval = receipt.get("executed_step_interval")
    executed = receipt.get("executed_steps")
    if receipt.get("error"):
        return Item("exchange", step=receipt.get("observation_step"), executed_steps=0,
                    label=str(receipt["error"]), detail=str(receipt.get("detail", "")))
    events = [e.get("type", "") for e in receipt.get("controller_events") or [] if isinstance(e, dict)]
    return Item("exchange", interval=tuple(interval) if interval else None, executed_steps=executed,
                label=", ".join(events), detail="")


def _gap_item(text: str) -> Item:
    body = _loads(text.removeprefix("<TRAJECTORY_GAP>").removesuffix("</TRAJECTORY_GAP>")) or {}
    interval = body.get("omitted_action_interval")
    chunks = (body.get("summary") or {}).get("chunks") or []
    notes = [c.get("execution", {}).get("execution_note", "") for c in chunks if isinstance(c, dict)]
    return Item("gap", interval=tuple(interval) if interval else None,
                label=f"{body.get('source', '')} {body.get('reason', '')}".strip(),
                detail=f"{len(chunks)} chunk(s) omitted" + (f"; last note: {notes[-1]}" if notes else ""))


def _action_dim(tool: dict[str, Any]) -> int | None:
    try:
        return int(tool["parameters"]["properties"]["actions"]["items"]["minItems"])
    except (KeyError, TypeError, ValueError):
        return None


def arm_names(spec: dict[str, Any] | None, action_dim: int | None) -> list[str]:
    """Arm names in action-row order, from the episode's ``spec.json`` (7 numbers per arm)."""
    arms = [str(a["name"]) for a in (spec or {}).get("arms") or [] if isinstance(a, dict) and "name" in a]
    if arms:
        return arms
    n = max(1, (action_dim or len(ARM_COLUMNS)) // len(ARM_COLUMNS))
    return ["arm"] if n == 1 else [f"arm{i}" for i in range(n)]


def step_bounds(spec: dict[str, Any] | None) -> tuple[float, float] | None:
    """Per-step translation (m) and rotation (rad) bounds the episode ran with."""
    try:
        assert spec is not None
        return float(spec["max_translation_m"]), float(spec["max_rotation_rad"])
    except AssertionError:
        return None
    except (KeyError, TypeError, ValueError):
        return None


def _score_at(progress: Sequence[dict[str, Any]], step: int | None) -> dict[str, Any] | None:
    if step is None:
        return None
    best = None
    for p in progress:  # sorted by step; the last record of a step wins
        if p.get("step", 0) > step:
            break
        best = p
    return best


def load_episode(run_dir: str | os.PathLike, key: str, row: dict[str, Any] | None = None) -> EpisodeView:
    """Everything one episode's page shows, read from ``episodes/<key>/``."""
    ep_dir = Path(run_dir) / "episodes" / key
    progress = sorted(read_jsonl(ep_dir / "progress.jsonl"), key=lambda p: p.get("step", 0))
    receipts: dict[int, list[tuple[str, dict[str, Any]]]] = {}
    for rec in read_jsonl(ep_dir / "receipts.jsonl"):
        entry = (rec.get("kind", ""), rec.get("receipt") or {})
        receipts.setdefault(int(rec.get("call", -1)), []).append(entry)
    indices = sorted({int(p.stem) for d in ("requests", "replies") for p in (ep_dir / d).glob("[0-9]*.json")
                      if p.stem.isdigit()} | {i for i in receipts if i >= 0})
    calls = []
    previous: dict[str, Any] | None = None
    for i in indices:
        req = _read_json(ep_dir / "requests" / f"{i:04d}.json")
        call = CallView(i, parse_request(req) if isinstance(req, dict) else None,
                        _read_json(ep_dir / "replies" / f"{i:04d}.json"), receipts.get(i, []))
        if isinstance(req, dict):
            call.changes = request_diff.diff(previous, req) if previous is not None else None
            previous = req
        _parse_arguments(call)
        if call.request is not None:
            call.score_before = _score_at(progress, call.request.step)
            end = next((r.get("executed_step_interval") for _, r in call.receipts
                        if r.get("executed_steps")), None)
            call.score_after = _score_at(progress, end[1]) if end else call.score_before
        calls.append(call)
    first = next((c.request for c in calls if c.request is not None), None)
    spec = _read_json(ep_dir / "spec.json")
    spec = spec if isinstance(spec, dict) else None
    view = EpisodeView(key, ep_dir, row, calls, progress, arm_names(spec, first.action_dim if first else None),
                       step_bounds(spec), spec=spec, has_video=(ep_dir / "video.mp4").exists())
    if spec is None:
        view.notes.append("This episode has no spec.json (an older run directory): arms are numbered and "
                          "bounds are not drawn.")
    if row is None:
        view.notes.append("This episode has no row in results.jsonl yet: it is running or was interrupted.")
    return view


def _parse_arguments(call: CallView) -> None:
    call_json = (call.reply or {}).get("call")
    if not call_json:
        return
    args = _loads(call_json.get("arguments", ""))
    if not isinstance(args, dict):
        call.arguments_error = "the act arguments are not a JSON object"
        return
    call.note = str(args.get("execution_note", ""))
    rows = args.get("actions")
    try:
        call.actions = [[float(v) for v in row] for row in rows]
    except (TypeError, ValueError):
        call.arguments_error = "the actions are not a numeric matrix"


def episode_keys(run_dir: Path, rows: Sequence[dict[str, Any]]) -> list[str]:
    """Episodes with a result row first (in results order), then unfinished ones on disk."""
    keys = [r["key"] for r in rows if r.get("key")]
    on_disk = sorted(p.name for p in (run_dir / "episodes").glob("*") if p.is_dir()) \
        if (run_dir / "episodes").is_dir() else []
    return list(dict.fromkeys([*keys, *on_disk]))


# --------------------------------------------------------------------------------------------------
# Small SVG plots
# --------------------------------------------------------------------------------------------------

AXIS_COLORS = ("#d1495b", "#3b9b5a", "#3572b0")  # x, y, z as the red/green/blue axes convention


def _nice_limit(values: Iterable[float], floor: float) -> float:
    m = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    m = max(m, floor)
    exp = 10 ** math.floor(math.log10(m))
    for f in (1, 2, 2.5, 5, 10):
        if m <= f * exp:
            return f * exp
    return 10 * exp


def _fmt_num(v: float) -> str:
    return f"{v:g}" if abs(v) >= 0.01 or v == 0 else f"{v:.1e}"


def _panel(title: str, series: Sequence[Sequence[float]], colors: Sequence[str], names: Sequence[str],
           lim: tuple[float, float], executed: tuple[int, int] | None, ref: float | None = None,
           w: int = 190, h: int = 112) -> str:
    """One small line plot over chunk rows; the executed prefix is shaded."""
    left, right, top, bottom = 30, 6, 14, 16
    pw, ph = w - left - right, h - top - bottom
    n = max((len(s) for s in series), default=0)
    lo, hi = lim
    x = (lambda i: left + (pw * i / (n - 1) if n > 1 else pw / 2))
    y = (lambda v: top + ph * (hi - max(lo, min(hi, v))) / ((hi - lo) or 1.0))
    out = [f'<svg class="panel" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img" '
           f'aria-label="{esc(title)}"><title>{esc(title)}</title>']
    if executed is not None and n:
        a, b = executed
        xa = x(a) - (pw / (2 * (n - 1)) if n > 1 else pw / 2)
        xb = x(b) + (pw / (2 * (n - 1)) if n > 1 else pw / 2)
        xa, xb = max(left, xa), min(left + pw, xb)
        out.append(f'<rect x="{xa:.1f}" y="{top}" width="{max(0, xb - xa):.1f}" height="{ph}" class="exec"/>')
    out.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" class="frame"/>')
    if lo < 0 < hi:
        out.append(f'<line x1="{left}" x2="{left + pw}" y1="{y(0):.1f}" y2="{y(0):.1f}" class="zero"/>')
    if ref is not None:
        for r in (ref, -ref):
            if lo <= r <= hi:
                out.append(f'<line x1="{left}" x2="{left + pw}" y1="{y(r):.1f}" y2="{y(r):.1f}" class="bound"/>')
    for s, color, name in zip(series, colors, names):
        pts = " ".join(f"{x(i):.1f},{y(v):.1f}" for i, v in enumerate(s) if math.isfinite(v))
        if not pts:
            continue
        out.append(f'<polyline points="{pts}" fill="none" stroke="{color}" stroke-width="1.6">'
                   f'<title>{esc(name)}: {", ".join(_fmt_num(v) for v in s)}</title></polyline>')
        if n <= 12:
            out.extend(f'<circle cx="{x(i):.1f}" cy="{y(v):.1f}" r="1.8" fill="{color}"/>'
                       for i, v in enumerate(s) if math.isfinite(v))
    out.append(f'<text x="{left}" y="10" class="ptitle">{esc(title)}</text>')
    out.append(f'<text x="{left - 3}" y="{top + 7}" class="tick" text-anchor="end">{_fmt_num(hi)}</text>')
    out.append(f'<text x="{left - 3}" y="{top + ph}" class="tick" text-anchor="end">{_fmt_num(lo)}</text>')
    out.append(f'<text x="{left}" y="{h - 3}" class="tick">0</text>')
    if n > 1:
        out.append(f'<text x="{left + pw}" y="{h - 3}" class="tick" text-anchor="end">{n - 1}</text>')
    out.append("</svg>")
    return "".join(out)


def act_plot(actions: Sequence[Sequence[float]], arms: Sequence[str], executed: tuple[int, int] | None,
             bounds: tuple[float, float] | None) -> str:
    """Per arm: translation increments (mm), rotation increments (mrad), gripper target."""
    width = len(ARM_COLUMNS)
    blocks = []
    # One scale for all arms and rows, never tighter than the bound, so calls compare at a glance.
    def values(lo: int) -> Iterable[float]:
        return (1000 * v for r in actions for a in range(len(arms)) for v in r[a * width + lo:a * width + lo + 3])

    tmax = _nice_limit(values(0), 1000 * bounds[0] if bounds else 1.0)
    rmax = _nice_limit(values(3), 1000 * bounds[1] if bounds else 1.0)
    for a, name in enumerate(arms):
        cols = [[float(r[a * width + c]) if len(r) > a * width + c else float("nan") for r in actions]
                for c in range(width)]
        trans = [[1000 * v for v in cols[c]] for c in range(3)]
        rot = [[1000 * v for v in cols[c]] for c in range(3, 6)]
        panels = [
            _panel("translation mm", trans, AXIS_COLORS, ("dx", "dy", "dz"), (-tmax, tmax), executed,
                   1000 * bounds[0] if bounds else None),
            _panel("rotation mrad", rot, AXIS_COLORS, ("rx", "ry", "rz"), (-rmax, rmax), executed,
                   1000 * bounds[1] if bounds else None),
            _panel("gripper", [cols[6]], ("#6b4fa0",), ("gripper",), (0.0, 1.0), executed, w=112),
        ]
        label = f'<div class="armname">{esc(name)}</div>' if len(arms) > 1 else ""
        blocks.append(f'<div class="arm">{label}{"".join(panels)}</div>')
    legend = ('<div class="legend"><i style="background:#d1495b"></i>x <i style="background:#3b9b5a"></i>y '
              '<i style="background:#3572b0"></i>z <i class="sw-exec"></i>executed rows '
              '<i class="sw-bound"></i>per-step bound (norm)</div>')
    return f'<div class="actplot">{"".join(blocks)}{legend}</div>'


def score_strip(view: EpisodeView, step_limit: int | None) -> str:
    """Score over control steps, with one marker per model call (linking to its card)."""
    w, h, left, right, top, bottom = 1100, 120, 36, 12, 12, 26
    pw, ph = w - left - right, h - top - bottom
    # Zoomed to the steps the episode used: a short success in a long limit stays readable.
    last = max([p.get("step", 0) for p in view.progress]
               + [c.request.step for c in view.calls if c.request is not None] + [1])
    xmax = last + max(1, round(0.02 * last))
    x = (lambda s: left + pw * s / xmax)
    y = (lambda v: top + ph * (1 - v / 100))
    out = [f'<svg class="strip" viewBox="0 0 {w} {h}" role="img" aria-label="score over steps">']
    out.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" class="frame"/>')
    for v in (50, 100):
        out.append(f'<line x1="{left}" x2="{left + pw}" y1="{y(v):.1f}" y2="{y(v):.1f}" class="grid"/>'
                   f'<text x="{left - 4}" y="{y(v) + 4:.1f}" class="tick" text-anchor="end">{v}</text>')
    if view.progress:
        pts, prev, seen = [], None, set()
        for p in view.progress:
            s, v = p.get("step", 0), float(p.get("score", 0))
            if prev is not None:
                pts.append(f"{x(s):.1f},{y(prev):.1f}")
            pts.append(f"{x(s):.1f},{y(v):.1f}")
            prev = v
            for stage in p.get("stages") or []:
                if stage not in seen:
                    seen.add(stage)
                    end = x(s) > left + 0.85 * pw  # keep a late stage's label inside the frame
                    anchor = ' text-anchor="end"' if end else ""
                    out.append(f'<text x="{x(s) + (-3 if end else 3):.1f}" y="{y(v) - 3:.1f}" class="stage"'
                               f'{anchor}>{esc(stage)}</text>')
        out.insert(2, f'<polyline points="{" ".join(pts)}" class="scoreline"/>')
    same_step: dict[int, int] = {}
    for c in view.calls:
        if c.request is None:
            continue
        # Retries from one observation share a step: fan them out so each stays clickable.
        k = same_step[c.request.step] = same_step.get(c.request.step, -1) + 1
        cx = x(c.request.step) + 4 * k
        out.append(f'<a href="#call-{c.index}"><line x1="{cx:.1f}" x2="{cx:.1f}" y1="{top + ph}" '
                   f'y2="{top + ph + 8}" class="mark k-{c.kind}"><title>call {c.index} at step '
                   f'{c.request.step}: {esc(KIND_LABELS.get(c.kind, c.kind))}</title></line></a>')
    out.append(f'<text x="{left}" y="{h - 2}" class="tick">step 0</text>')
    limit = f" (limit {step_limit})" if step_limit else ""
    out.append(f'<text x="{left + pw}" y="{h - 2}" class="tick" text-anchor="end">step {xmax}{limit}</text>')
    out.append(f'<text x="{left + pw / 2:.0f}" y="{h - 2}" class="tick" text-anchor="middle">'
               f'privileged score (never shown to the model) · ticks: model calls</text>')
    out.append("</svg>")
    return "".join(out)


# --------------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------------

CSS = """
:root{--fg:#1d232b;--muted:#68717d;--line:#dde1e6;--bg:#f6f7f9;--card:#fff;--accent:#3572b0;
--ok:#2f8f4e;--warn:#c77c0e;--bad:#c0392b;--hold:#7b4fb0}
*{box-sizing:border-box}
body{margin:0;font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"Helvetica Neue",Arial,sans-serif;
color:var(--fg);background:var(--bg)}
main{max-width:1440px;margin:0 auto;padding:20px 24px 60px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 10px}h3{font-size:15px;margin:0}
a{color:var(--accent);text-decoration:none}a:hover{text-decoration:underline}
.sub{color:var(--muted);margin:0 0 16px}.muted{color:var(--muted)}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:12px 0}
.stat{background:var(--card);border:1px solid var(--line);border-radius:8px;padding:8px 14px;min-width:120px}
.stat b{display:block;font-size:20px}.stat>span{color:var(--muted);font-size:12px}
table{border-collapse:collapse;background:var(--card);border:1px solid var(--line);
font-variant-numeric:tabular-nums}
th,td{padding:5px 10px;border-bottom:1px solid var(--line);text-align:left;white-space:nowrap}
th{background:#eef1f4;font-weight:600;font-size:12.5px}td.n,th.n{text-align:right}
tr:hover td{background:#f8fafc}
.plots{display:flex;flex-wrap:wrap;gap:12px}.plots img{background:#fff;border:1px solid var(--line);
border-radius:6px;max-width:100%;height:auto}
.pill{display:inline-block;border-radius:10px;padding:0 8px;font-size:12px;font-weight:600;color:#fff;
background:var(--muted)}
.k-execution{background:var(--ok);stroke:var(--ok)}
.k-invalid,.k-vetoed,.k-rejected{background:var(--warn);stroke:var(--warn)}
.k-no_call{background:var(--bad);stroke:var(--bad)}.k-safety_hold{background:var(--hold);stroke:var(--hold)}
.k-no_receipt{background:var(--muted);stroke:var(--muted)}
.yes{color:var(--ok);font-weight:600}.no{color:var(--bad)}
.note{background:#fff8e6;border:1px solid #f0e0b0;padding:8px 12px;border-radius:6px}
.top{display:flex;gap:20px;align-items:flex-start;flex-wrap:wrap}
video{background:#000;border-radius:6px;max-width:100%;max-height:340px}
svg.strip{width:100%;height:auto;background:var(--card);border:1px solid var(--line);border-radius:6px}
svg .frame{fill:none;stroke:#c9ced5}svg .grid{stroke:#eceff2}svg .zero{stroke:#c9ced5;stroke-dasharray:2 2}
svg .bound{stroke:#c0392b;stroke-dasharray:4 3;stroke-width:1;opacity:.7}
svg .exec{fill:#e3f3e8}svg .scoreline{fill:none;stroke:#3572b0;stroke-width:2}
svg .mark{stroke-width:3}svg text{font:10px system-ui,sans-serif;fill:#68717d}
svg .stage{fill:#1d232b;font-size:11px}svg .ptitle{fill:#1d232b;font-weight:600}
.call{background:var(--card);border:1px solid var(--line);border-radius:10px;margin:14px 0;padding:12px 16px;
scroll-margin-top:10px}
.call:target{outline:2px solid var(--accent)}
.callhead{display:flex;flex-wrap:wrap;gap:8px 16px;align-items:baseline;border-bottom:1px solid var(--line);
padding-bottom:8px;margin-bottom:10px}
.callhead .kv{color:var(--muted);font-size:13px}.callhead .kv b{color:var(--fg);font-weight:600}
.sect{display:flex;gap:10px;align-items:flex-start;margin:6px 0}
.sect>.lab{flex:0 0 64px;font-size:11px;font-weight:700;letter-spacing:.06em;color:var(--muted);
padding-top:4px;text-transform:uppercase}
.strip-items{display:flex;flex-wrap:wrap;gap:6px;align-items:center}
figure{margin:0;position:relative}
figure img{display:block;height:64px;width:auto;border-radius:4px;border:1px solid var(--line);
background:#e9ecef;cursor:zoom-in;image-rendering:auto}
figure.current img{height:150px;border:2px solid var(--accent)}
figure figcaption{font-size:11px;color:var(--muted);text-align:center}
figure.current figcaption{color:var(--accent);font-weight:600}
img.missing{outline:2px solid var(--bad)}
.chip{font-size:11px;border-radius:4px;padding:2px 6px;border:1px solid var(--line);color:var(--muted);
background:#fafbfc;max-width:260px}
.chip.gap{border-style:dashed;border-color:#9aa3ad;color:#3d4650}
.chip.rej{border-color:#e5b3ad;background:#fdf0ee;color:var(--bad)}
.chip.demo{border:none;background:none;font-weight:700;color:var(--muted)}
.arrow{color:#9aa3ad;font-size:11px;white-space:nowrap}
.body{display:grid;grid-template-columns:auto auto minmax(300px,1fr);gap:16px;margin-top:10px;
align-items:start}
@media (max-width:1100px){.body{grid-template-columns:1fr}}
.now{width:min-content}.now .strip-items{margin-top:6px}.cap{font-size:12px;margin-bottom:3px}
.actplot{display:flex;flex-direction:column;gap:4px}.arm{display:flex;gap:4px;align-items:center}
.armname{writing-mode:vertical-rl;transform:rotate(180deg);font-size:11px;font-weight:700;color:var(--muted)}
.legend{font-size:11px;color:var(--muted)}.legend i{display:inline-block;width:10px;height:3px;
margin:0 3px 2px 8px;vertical-align:middle}
.legend .sw-exec{background:#e3f3e8;height:10px;border:1px solid #c9ced5}
.legend .sw-bound{border-top:1px dashed #c0392b;height:0}
dl{margin:0;display:grid;grid-template-columns:max-content 1fr;gap:2px 12px;font-size:13px}
dt{color:var(--muted)}dd{margin:0;word-break:break-word}
.exnote{font-style:italic}
details{margin-top:6px}summary{cursor:pointer;color:var(--accent);font-size:12.5px}
details.diff ul{margin:4px 0;padding-left:18px;font:11.5px ui-monospace,monospace}
details.diff li.add{color:#1e7d3a}details.diff li.drop{color:#a33}
pre{background:#f3f5f7;border:1px solid var(--line);border-radius:6px;padding:8px;font-size:11.5px;
max-height:340px;overflow:auto;white-space:pre-wrap;word-break:break-word}
#lightbox{position:fixed;inset:0;background:rgba(10,14,20,.88);display:none;align-items:center;
justify-content:center;flex-direction:column;z-index:10;cursor:zoom-out}
#lightbox.open{display:flex}#lightbox img{max-width:96vw;max-height:88vh;image-rendering:auto;
background:#000}#lightbox div{color:#eee;margin-top:8px;font-size:13px}
nav.crumbs{font-size:13px;margin-bottom:6px}
.calls{flex:1 1 480px;max-height:340px;overflow:auto;border-radius:6px}.calls table{width:100%}
.calls td,.calls th{padding:3px 8px;font-size:12.5px}.calls th{position:sticky;top:0}
td.trunc{max-width:320px;overflow:hidden;text-overflow:ellipsis;color:var(--muted)}
"""

# Marks each image once it loaded (or failed), for the reader and for the headless-browser test, and
# opens a clicked image full size; registered before any image so no load event is missed.
SCRIPT = """
document.addEventListener('load',function(e){var t=e.target;if(t.tagName==='IMG')t.classList.add('loaded')},true);
document.addEventListener('error',function(e){var t=e.target;if(t.tagName==='IMG'){t.classList.add('missing');
t.title='missing file: '+t.getAttribute('src')}},true);
document.addEventListener('click',function(e){var t=e.target,lb=document.getElementById('lightbox');if(!lb)return;
if(t.tagName==='IMG'&&t.closest('figure')){lb.querySelector('img').src=t.currentSrc||t.src;
lb.querySelector('div').textContent=t.alt;lb.classList.add('open');e.preventDefault()}
else if(t.closest('#lightbox')){lb.classList.remove('open')}});
document.addEventListener('keydown',function(e){if(e.key==='Escape'){var lb=document.getElementById('lightbox');
if(lb)lb.classList.remove('open')}});
"""


FINISHED_MARK = '<meta name="roboicl-episode" content="finished">'
"""In an episode page's head once it was built with the episode's result row."""


def _page(title: str, body: str, head: str = "") -> str:
    return (
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        "<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">"
        f"<meta name=\"generator\" content=\"roboicl viewer\">{head}<title>{esc(title)}</title>"
        f"<link rel=\"icon\" href=\"data:,\"><style>{CSS}</style><script>{SCRIPT}</script></head>"
        f"<body><main>{body}</main><div id=\"lightbox\"><img alt=\"\"><div></div></div></body></html>\n"
    )


def _n(v: Any, digits: int = 1) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.{digits}f}"
    return esc(str(v))


def _pct(v: Any) -> str:
    return "–" if v is None else f"{100 * float(v):.1f}%"


def _stat(value: str, label: str) -> str:
    return f'<div class="stat"><b>{value}</b><span>{esc(label)}</span></div>'


def _img(blob_prefix: str, item: Item, caption: str, alt: str) -> str:
    cls = ' class="current"' if item.current else ""
    w, h = item.width or 0, item.height or 0
    dims = f' width="{w}" height="{h}"' if w and h else ""
    return (f'<figure{cls}><img loading="lazy" decoding="async" src="{blob_prefix}{esc(item.sha256 or "")}.jpg"'
            f'{dims} alt="{esc(alt)}"><figcaption>{esc(caption)}</figcaption></figure>')


def _items_html(items: Sequence[Item], blob_prefix: str, source: str) -> str:
    out = []
    demo = 1
    for it in items:
        if it.kind == "obs":
            cap = ("current · step " if it.current else "step ") + str(it.step)
            out.append(_img(blob_prefix, it, cap, f"{source} observation at step {it.step}"
                            + (f" (demo {demo})" if source == "TRAIN" else "")))
        elif it.kind == "exchange":
            if it.executed_steps:
                iv = f"[{it.interval[0]},{it.interval[1]})" if it.interval else ""
                ev = f" · {it.label}" if it.label else ""
                out.append(f'<span class="arrow" title="act call and receipt">→ act {iv} '
                           f'{it.executed_steps} steps{esc(ev)} →</span>')
            else:
                out.append(f'<span class="chip rej" title="{esc(it.detail)}">✕ {esc(it.label or "rejected")}'
                           f' (0 steps)</span>')
        elif it.kind == "gap":
            iv = f"[{it.interval[0]},{it.interval[1]})" if it.interval else ""
            out.append(f'<span class="chip gap" title="{esc(it.detail)}">⋯ gap {iv} · {esc(it.label)}</span>')
        elif it.kind == "notice":
            out.append(f'<span class="chip rej" title="{esc(it.detail)}">! {esc(it.label)}</span>')
        elif it.kind == "demo_end":
            demo += 1
            out.append('<span class="chip demo">‖</span>')
    return "".join(out)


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


def _receipt_html(kind: str, r: dict[str, Any]) -> str:
    def v(name: str) -> str:
        return esc(str(r.get(name, "–")))

    rows = [("outcome", f'<span class="pill k-{esc(kind)}">{esc(KIND_LABELS.get(kind, kind))}</span>')]
    if r.get("error") or kind in ("invalid", "no_call"):
        rows.append(("rejection", f"<b>{esc(str(r.get('error', '')))}</b>"))
        if r.get("detail"):
            rows.append(("detail", esc(str(r["detail"]))))
    iv = r.get("executed_step_interval")
    span = esc(f"steps [{iv[0]}, {iv[1]})") if isinstance(iv, list) and len(iv) == 2 else ""
    if r.get("type") == "local_safety_hold_result" or kind == "safety_hold":
        rows.append(("hold", f"{v('reason')} · {span}"))
    if span and "predicted_steps" in r:
        idx = r.get("executed_prediction_indices_inclusive")
        prefix = esc(f"prediction rows {idx[0]}–{idx[1]}") if idx else "no rows"
        rows.append(("executed", f"<b>{v('executed_steps')}</b> of {v('predicted_steps')} predicted "
                                 f"(dispatched {v('dispatched_steps')}) · {span} · {prefix}"))
        if r.get("unexecuted_steps"):
            rows.append(("discarded", f"{v('unexecuted_steps')} row(s) not executed"))
    events = [e for e in r.get("controller_events") or [] if isinstance(e, dict)]
    if events:
        rows.append(("guard events", "<br>".join(
            f"<b>{esc(str(e.get('type', 'event')))}</b> " + esc(", ".join(
                f"{k}={_short(v)}" for k, v in e.items() if k != "type")) for e in events)))
    elif "controller_events" in r and r.get("controller_events") is not None:
        rows.append(("guard events", '<span class="muted">none</span>'))
    tracking = r.get("latest_tracking") or {}
    if isinstance(tracking, dict) and tracking:
        rows.append(("tracking", "; ".join(
            f"{esc(arm)}: {1000 * float(t.get('position_error_m', 0)):.1f} mm, "
            f"{math.degrees(float(t.get('orientation_error_rad', 0))):.1f}°"
            for arm, t in tracking.items() if isinstance(t, dict))))
    if r.get("reused_steps"):
        rows.append(("reused (gate)", esc(_short(r["reused_steps"]))))
    return "<dl>" + "".join(f"<dt>{k}</dt><dd>{v}</dd>" for k, v in rows) + "</dl>"


def _short(v: Any, limit: int = 160) -> str:
    s = v if isinstance(v, str) else json.dumps(v, separators=(",", ":"))
    return s if len(s) <= limit else s[: limit - 1] + "…"


def _score_text(p: dict[str, Any] | None) -> str:
    if p is None:
        return "–"
    stages = ", ".join(p.get("stages") or []) or "no stage"
    return f"{float(p.get('score', 0)):g} ({esc(stages)})"


def _call_html(call: CallView, view: EpisodeView, train_ref: tuple[str, ...] | None) -> str:
    req, reply = call.request, call.reply or {}
    usage = reply.get("usage") or {}
    approx = "≈" if usage.get("estimated") else ""
    head = [f'<h3>Call {call.index}</h3>',
            f'<span class="pill k-{esc(call.kind)}">{esc(KIND_LABELS.get(call.kind, call.kind))}</span>']
    if req is not None:
        head.append(f'<span class="kv">step <b>{req.step}</b></span>')
        head.append(f'<span class="kv">images <b>{req.image_count}</b></span>')
    before, after = call.score_before, call.score_after
    score = _score_text(before)
    if after is not None and before is not None and after.get("score") != before.get("score"):
        score += f" → <b>{_score_text(after)}</b>"
    head.append(f'<span class="kv">score so far <b>{score}</b></span>')
    head.append(f'<span class="kv">tokens in <b>{approx}{_n(usage.get("input_tokens"))}</b> · cached '
                f'<b>{approx}{_n(usage.get("cached_input_tokens"))}</b> ({_pct(usage.get("cache_hit_rate"))}) · '
                f'out <b>{_n(usage.get("output_tokens"))}</b></span>')
    if usage.get("latency_s") is not None:
        head.append(f'<span class="kv">latency <b>{float(usage["latency_s"]):.2f} s</b></span>')
    parts = [f'<section class="call" id="call-{call.index}"><div class="callhead">{"".join(head)}</div>']
    if call.changes is not None:
        parts.append(_diff_html(call.changes, call.index))
    prefix = "../../blobs/"
    if req is not None:
        if req.train:
            same = train_ref is not None and req.train_signature == train_ref
            text = ("same as shown above" if same else "differs from the first call: "
                    + _items_html(req.train, prefix, "TRAIN"))
            parts.append(f'<div class="sect"><div class="lab">Train</div><div class="strip-items muted">'
                         f'{_train_summary(req.train)} · {text}</div></div>')
        meta = req.meta
        memory, current, tail = _split_current(req.live)
        mem = ""
        if meta.get("interactions"):
            mem = (f'<div class="muted cap">{len(meta.get("shown") or [])} of {meta.get("interactions", 0)} '
                   f'interactions shown ({esc(str(meta.get("selector", "")))}), {meta.get("gaps", 0)} gap(s)</div>')
        strip = _items_html(memory, prefix, "LIVE") or '<span class="muted">no earlier interaction</span>'
        parts.append(f'<div class="sect"><div class="lab">Memory</div><div>{mem}'
                     f'<div class="strip-items">{strip}</div></div></div>')
    else:
        current, tail = None, []
        parts.append('<p class="muted">The request file is missing.</p>')
    parts.append('<div class="body"><div class="now">')
    if current is not None:
        parts.append(_items_html([current], prefix, "LIVE"))
    if tail:
        parts.append(f'<div class="strip-items" title="earlier proposals from this observation that executed '
                     f'nothing (the model sees them)">{_items_html(tail, prefix, "LIVE")}</div>')
    parts.append("</div><div>")
    executed = None
    for kind, r in call.receipts:
        idx = r.get("executed_prediction_indices_inclusive")
        if kind == "execution" and idx and r.get("executed_steps"):
            executed = (int(idx[0]), int(idx[1]))
    if call.actions:
        parts.append(act_plot(call.actions, view.arms, executed, view.bounds))
    elif call.arguments_error:
        parts.append(f'<p class="no">{esc(call.arguments_error)}</p>')
    parts.append("</div><div>")
    info = []
    if call.note:
        info.append(f'<dt>note</dt><dd class="exnote">“{esc(call.note)}”</dd>')
    elif reply.get("call") is None and reply:
        info.append(f'<dt>reply</dt><dd class="no">{esc(reply.get("error") or "no act call")}</dd>')
    parts.append(f"<dl>{''.join(info)}</dl>" if info else "")
    for kind, r in call.receipts:
        parts.append(_receipt_html(kind, r))
    reasoning = ((reply.get("call") or {}).get("reasoning")) or []
    if reasoning:
        parts.append(f"<details><summary>model reasoning ({len(reasoning)})</summary>"
                     f"<pre>{esc(chr(10).join(map(str, reasoning)))}</pre></details>")
    raw = {"actions": call.actions, "receipts": [{"kind": k, "receipt": r} for k, r in call.receipts]}
    parts.append(f'<details><summary>act matrix and receipt JSON</summary><pre>{esc(json.dumps(raw, indent=1))}'
                 f'</pre></details>')
    files = [f'<a href="{d}/{call.index:04d}.json">{name}</a>'
             for d, name, there in (("requests", "request", req), ("replies", "reply", call.reply)) if there]
    if files:
        parts.append(f'<div class="muted" style="font-size:12px;margin-top:6px">files: {" · ".join(files)}</div>')
    parts.append("</div></div></section>")
    return "".join(parts)


def _diff_html(change: Any, index: int) -> str:
    """What this request changed against the previous one (collapsed): shared prefix, new, dropped."""
    items = [f'<li class="add">+ {esc(s)}</li>' for s in change.added]
    items += [f'<li class="drop">− {esc(s)}</li>' for s in change.dropped]
    note = " · instructions or tool changed" if change.instructions_changed else ""
    return (f'<details class="diff"><summary>request vs call {index - 1}: first {change.shared_prefix} messages '
            f'shared, {len(change.added)} new, {len(change.dropped)} dropped{note}</summary>'
            f'<ul>{"".join(items) or "<li>nothing changed</li>"}</ul></details>')


def _calls_table(view: EpisodeView) -> str:
    """One line per call, linking to its card: the episode at a glance."""
    out = ['<div class="calls"><table id="calls"><tr><th class="n">call</th><th class="n">step</th>'
           '<th>outcome</th><th class="n">rows</th><th class="n">score</th><th class="n">tokens in</th>'
           '<th class="n">cached</th><th>note</th></tr>']
    for c in view.calls:
        usage = (c.reply or {}).get("usage") or {}
        executed = next((r for k, r in c.receipts if k == "execution"), None)
        rows = f"{executed.get('executed_steps', 0)}/{executed.get('predicted_steps', '?')}" if executed else "0"
        score = _n(float(c.score_before["score"]), 0) if c.score_before else "–"
        note = c.note or (c.reply or {}).get("error") or c.arguments_error or ""
        out.append(f'<tr><td class="n"><a href="#call-{c.index}">{c.index}</a></td>'
                   f'<td class="n">{c.request.step if c.request else "–"}</td>'
                   f'<td><span class="pill k-{esc(c.kind)}">{esc(KIND_LABELS.get(c.kind, c.kind))}</span></td>'
                   f'<td class="n">{rows}</td><td class="n">{score}</td>'
                   f'<td class="n">{_n(usage.get("input_tokens"))}</td>'
                   f'<td class="n">{_pct(usage.get("cache_hit_rate"))}</td>'
                   f'<td class="trunc" title="{esc(note)}">{esc(note)}</td></tr>')
    out.append("</table></div>")
    return "".join(out)


def episode_html(view: EpisodeView, run_title: str) -> str:
    row = view.row or {}
    title = f"{row.get('task', view.key)} · layout {row.get('layout', '?')}" if row else view.key
    body = [f'<nav class="crumbs"><a href="../../{PAGE}">← {esc(run_title)}</a></nav>',
            f"<h1>{esc(title)}</h1><p class=\"sub\">episode <code>{esc(view.key)}</code>"
            + (f" · model {esc(str(row.get('model')))}" if row.get("model") else "")
            + (f" · {row.get('shots')} shot(s), memory {esc(str(row.get('memory')))} (B={row.get('memory_slots')})"
               if row else "") + "</p>"]
    for note in view.notes:
        body.append(f'<p class="note">{esc(note)}</p>')
    if row:
        ok = '<span class="yes">yes</span>' if row.get("success") else '<span class="no">no</span>'
        body.append('<div class="cards">' + "".join([
            _stat(_n(float(row.get("score", 0))), "score"), _stat(ok, "success"),
            _stat(esc(", ".join(row.get("stages") or []) or "–"), "stages reached"),
            _stat(f"{row.get('steps')} / {row.get('step_limit')}", "steps / limit"),
            _stat(_n(row.get("model_calls")), f"model calls (H={row.get('horizon')})"),
            _stat(f"{_n(row.get('rejected_calls'))} / {_n(row.get('safety_holds'))}", "rejected / holds"),
            _stat(_pct(row.get("cache_hit_rate")),
                  "cache hit" + (" (estimated)" if row.get("tokens_estimated") else "")),
            _stat(_n(row.get("wall_seconds")) + " s", "wall time"),
        ]) + "</div>")
    top = []
    if view.has_video:
        poster = next((f' poster="../../blobs/{esc(c.request.live[0].sha256 or "")}.jpg"' for c in view.calls
                       if c.request is not None and c.request.live and c.request.live[0].kind == "obs"), "")
        top.append(f'<div><video src="video.mp4" controls muted preload="metadata" width="560"{poster}></video>'
                   '<div class="muted" style="font-size:12px">camera mosaic at decision points, with the step '
                   'and the privileged score</div></div>')
    if view.calls:
        top.append(_calls_table(view))
    body.append(f'<div class="top">{"".join(top)}</div>' if top else "")
    body.append("<h2>Score and calls</h2>" + score_strip(view, row.get("step_limit")))
    first_request = next((c.request for c in view.calls if c.request is not None), None)
    if first_request is not None and first_request.instructions:
        body.append(f'<details class="instructions"><summary>Instructions the model read '
                    f'({len(first_request.instructions):,} characters, the same in every request)</summary>'
                    f'<pre>{esc(first_request.instructions)}</pre></details>')
    first = next((c.request for c in view.calls if c.request is not None and c.request.train), None)
    train_ref = first.train_signature if first else None
    if first is not None:
        body.append(f"<h2>Demonstration context (TRAIN)</h2><p class=\"muted\">{_train_summary(first.train)}; "
                    "fixed for the whole episode and sent first in every request.</p>"
                    f'<div class="strip-items">{_items_html(first.train, "../../blobs/", "TRAIN")}</div>')
    body.append(f"<h2>Model calls ({len(view.calls)})</h2>")
    if not view.calls:
        body.append('<p class="muted">No model calls recorded.</p>')
    body.extend(_call_html(c, view, train_ref) for c in view.calls)
    return _page(f"{title} — RoboICL", "".join(body), FINISHED_MARK if view.row else "")


def index_html(run_dir: Path, rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> str:
    title = f"RoboICL run {run_dir.resolve().name}"
    s = summarise(rows)
    prov = _read_json(run_dir / "provenance.json") or {}
    sub = []
    if rows:
        sub.append("model " + ", ".join(sorted({str(r.get("model")) for r in rows})))
        sub.append("shots " + ", ".join(str(v) for v in sorted({r.get("shots") for r in rows})))
        sub.append("memory " + ", ".join(sorted({str(r.get("memory")) for r in rows})))
    if prov.get("git_revision"):
        sub.append(f"git {prov['git_revision'][:10]}" + (" (dirty)" if prov.get("git_dirty") else ""))
    if prov.get("created_unix"):
        sub.append(time.strftime("%Y-%m-%d %H:%M", time.localtime(prov["created_unix"])))
    body = [f"<h1>{esc(title)}</h1><p class=\"sub\">{esc(' · '.join(sub))}</p>"]
    if s["privileged"]:
        body.append('<p class="note">The scripted model reads simulator state a VLM never sees; its scores '
                    "measure the harness, not a policy.</p>")
    res = s["resources"]
    est = " (estimated)" if res["tokens_estimated"] else ""
    body.append('<div class="cards">' + "".join([
        _stat(_n(s["overall"]), "Overall (mean of task means)"), _stat(_n(s["episodes"]), "episodes"),
        _stat(_n(res["model_calls"]), "model calls"), _stat(_n(res["tokens_in"]), "tokens in" + est),
        _stat(_pct(res["cache_hit_rate"]), "cache hit" + est),
        _stat(_n(res["cost_usd"], 4) if res["cost_usd"] else "–", "cost USD"),
        _stat(_n(res["wall_seconds"]) + " s", "wall time"),
    ]) + "</div>")
    if s["tasks"]:
        body.append('<h2>Tasks</h2><table id="tasks"><tr><th>task</th><th>category</th><th class="n">episodes</th>'
                    '<th class="n">mean score</th><th class="n">success rate</th><th class="n">mean calls</th>'
                    '<th class="n">mean steps</th></tr>')
        for name, t in s["tasks"].items():
            body.append(f'<tr><td>{esc(name)}</td><td>{esc(t["category"])}</td><td class="n">{t["episodes"]}</td>'
                        f'<td class="n">{_n(t["mean_score"])}</td><td class="n">{_pct(t["success_rate"])}</td>'
                        f'<td class="n">{_n(t["mean_model_calls"])}</td><td class="n">{_n(t["mean_steps"])}</td></tr>')
        body.append("</table>")
        body.append('<table style="margin-top:10px"><tr><th>category</th><th class="n">mean of task means</th></tr>'
                    + "".join(f'<tr><td>{esc(c)}</td><td class="n">{_n(v)}</td></tr>'
                              for c, v in s["categories"].items())
                    + "</table>")
    plots = [p for p in ("scores.png", "calls.png") if (run_dir / p).exists()]
    if plots:
        body.append('<h2>Plots</h2><div class="plots">' + "".join(
            f'<a href="{p}"><img src="{p}" loading="lazy" width="1100" height="396" style="width:540px" '
            f'alt="{p}"></a>' for p in plots) + "</div>")
    by_key = {r.get("key"): r for r in rows}
    body.append(f'<h2>Episodes ({len(keys)})</h2><table id="episodes"><tr><th>episode</th><th>task</th>'
                '<th class="n">layout</th><th class="n">seed</th><th class="n">score</th><th>success</th>'
                '<th>stages</th><th class="n">steps</th><th class="n">calls</th><th class="n">rejected</th>'
                '<th class="n">holds</th><th class="n">tokens in</th><th class="n">cache hit</th>'
                '<th class="n">wall s</th><th>video</th></tr>')
    for key in keys:
        r = by_key.get(key)
        link = f'<a href="episodes/{esc(key)}/{PAGE}">{esc(key)}</a>'
        video = f'<a href="episodes/{esc(key)}/video.mp4">mp4</a>' \
            if (run_dir / "episodes" / key / "video.mp4").exists() else "–"
        if r is None:
            body.append(f'<tr><td>{link}</td><td colspan="13" class="muted">unfinished (no result row)</td>'
                        f"<td>{video}</td></tr>")
            continue
        ok = '<span class="yes">yes</span>' if r.get("success") else '<span class="no">no</span>'
        body.append(
            f'<tr><td>{link}</td><td>{esc(str(r.get("task")))}</td><td class="n">{r.get("layout")}</td>'
            f'<td class="n">{r.get("seed")}</td><td class="n">{_n(float(r.get("score", 0)))}</td><td>{ok}</td>'
            f'<td>{esc(", ".join(r.get("stages") or []))}</td><td class="n">{r.get("steps")}</td>'
            f'<td class="n">{r.get("model_calls")}</td><td class="n">{r.get("rejected_calls")}</td>'
            f'<td class="n">{r.get("safety_holds")}</td><td class="n">{_n(r.get("tokens_in"))}</td>'
            f'<td class="n">{_pct(r.get("cache_hit_rate"))}</td><td class="n">{_n(r.get("wall_seconds"))}</td>'
            f"<td>{video}</td></tr>")
    body.append("</table>")
    return _page(title, "".join(body))


# --------------------------------------------------------------------------------------------------
# Writing and serving
# --------------------------------------------------------------------------------------------------


def check_run_dir(run_dir: str | os.PathLike) -> Path:
    """The run directory as a Path, or ValueError naming what to pass instead."""
    path = Path(run_dir)
    if not path.is_dir():
        raise ValueError(f"{path} is not a directory; pass a run directory (runs/... or multirun/.../N).")
    if not (path / "results.jsonl").exists() and not (path / "episodes").is_dir():
        raise ValueError(f"{path} holds neither results.jsonl nor episodes/; pass a run directory "
                         "(runs/... or multirun/.../N).")
    return path


def _newest_mtime(ep_dir: Path) -> float:
    newest = 0.0
    for sub in (ep_dir, ep_dir / "requests", ep_dir / "replies"):
        try:
            newest = max([newest, sub.stat().st_mtime, *(e.stat().st_mtime for e in os.scandir(sub))])
        except OSError:
            continue
    return newest


def write_episode_page(run_dir: str | os.PathLike, key: str, row: dict[str, Any] | None = None,
                       force: bool = False) -> Path:
    """Write ``episodes/<key>/viewer.html`` unless it is newer than every file of the episode and
    already holds the result row (if there is one): a long run's index stays cheap to refresh."""
    run_dir = Path(run_dir)
    page = run_dir / "episodes" / key / PAGE
    if not force and page.exists() and page.stat().st_mtime >= _newest_mtime(page.parent):
        with open(page, encoding="utf-8", errors="replace") as fh:
            finished = FINISHED_MARK in fh.read(4096)
        if finished or row is None:
            return page
    view = load_episode(run_dir, key, row)
    atomic_write_text(page, episode_html(view, f"RoboICL run {run_dir.resolve().name}"))
    return page


def write_report(run_dir: str | os.PathLike, force: bool = False) -> Path:
    """Write the run's ``viewer.html`` and every episode's page; returns the index path."""
    run_dir = check_run_dir(run_dir)
    rows = read_jsonl(run_dir / "results.jsonl")
    keys = episode_keys(run_dir, rows)
    by_key = {r.get("key"): r for r in rows}
    for key in keys:
        if (run_dir / "episodes" / key).is_dir():
            write_episode_page(run_dir, key, by_key.get(key), force=force)
    index = run_dir / PAGE
    atomic_write_text(index, index_html(run_dir, rows, [k for k in keys if (run_dir / "episodes" / k).is_dir()
                                                        or k in by_key]))
    return index


class _Handler(SimpleHTTPRequestHandler):
    """Static files from the run directory with byte ranges (video seeking); pages rebuilt when stale."""

    run_dir: Path

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's signature
        pass

    def do_GET(self) -> None:  # noqa: N802
        path = unquote(urlsplit(self.path).path)
        if path in ("/", f"/{PAGE}"):
            write_report(self.run_dir)
            if path == "/":
                self.send_response(HTTPStatus.FOUND)
                self.send_header("Location", f"/{PAGE}")
                self.end_headers()
                return
        m = re.fullmatch(rf"/episodes/([^/]+)/{re.escape(PAGE)}", path)
        if m and (self.run_dir / "episodes" / m.group(1)).is_dir():
            rows = {r.get("key"): r for r in read_jsonl(self.run_dir / "results.jsonl")}
            write_episode_page(self.run_dir, m.group(1), rows.get(m.group(1)))
        if "Range" in self.headers and not path.endswith(".html"):
            return self._send_range(path)
        super().do_GET()

    def _send_range(self, path: str) -> None:
        file = Path(self.translate_path(path))
        m = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers["Range"].strip())
        if not file.is_file() or not m or not (m.group(1) or m.group(2)):
            return super().do_GET()
        size = file.stat().st_size
        if m.group(1):
            start = int(m.group(1))
            end = min(int(m.group(2)), size - 1) if m.group(2) else size - 1
        else:
            start, end = max(0, size - int(m.group(2))), size - 1
        if start >= size or start > end:
            self.send_response(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
            self.send_header("Content-Range", f"bytes */{size}")
            self.end_headers()
            return
        self.send_response(HTTPStatus.PARTIAL_CONTENT)
        self.send_header("Content-Type", self.guess_type(str(file)))
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        with open(file, "rb") as fh:
            fh.seek(start)
            remaining = end - start + 1
            while remaining > 0:
                chunk = fh.read(min(1 << 16, remaining))
                if not chunk:
                    break
                self.wfile.write(chunk)
                remaining -= len(chunk)

    def end_headers(self) -> None:
        if not self.headers.get("Range"):
            self.send_header("Accept-Ranges", "bytes")
        # Pages change while a run is in progress; blobs never change (content-addressed).
        if self.path.endswith(".html") or self.path == "/":
            self.send_header("Cache-Control", "no-cache")
        super().end_headers()


def serve(run_dir: str | os.PathLike, port: int = 0, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """An HTTP server for the run directory on ``host:port`` (0 picks a free port); call serve_forever."""
    run_dir = check_run_dir(run_dir).resolve()
    handler = type("RunHandler", (_Handler,), {"run_dir": run_dir})
    server = ThreadingHTTPServer((host, port), partial(handler, directory=str(run_dir)))
    server.daemon_threads = True
    return server


def serve_in_thread(run_dir: str | os.PathLike,
                    port: int = 0) -> tuple[ThreadingHTTPServer, threading.Thread]:
    """``serve`` on a daemon thread (tests, notebooks); stop it with ``shutdown()``."""
    server = serve(run_dir, port)
    thread = threading.Thread(target=server.serve_forever, name="roboicl-viewer", daemon=True)
    thread.start()
    return server, thread


# --------------------------------------------------------------------------------------------------
# Rerun recording (optional extra)
# --------------------------------------------------------------------------------------------------

def camera_tiles(spec: dict[str, Any] | None) -> list[tuple[str, int, int]]:
    """(camera, x0, x1) of each tile of the mosaic, from ``spec.json``; [] for one camera."""
    cams = [c for c in (spec or {}).get("cameras") or [] if isinstance(c, dict)]
    if len(cams) < 2:
        return []
    return [(str(c["name"]), int(c["tile_x"][0]), int(c["tile_x"][1])) for c in cams]


def state_prefixes(spec: dict[str, Any] | None, arms: Sequence[str]) -> dict[str, str]:
    """Each arm's robot_state key prefix (``""`` for a single arm, e.g. ``"left_"`` for two)."""
    found = {str(a.get("name")): str(a.get("state_prefix", "")) for a in (spec or {}).get("arms") or []
             if isinstance(a, dict)}
    return {arm: found.get(arm, "") for arm in arms}


def _pose(state: dict[str, Any] | None, prefix: str) -> list[float] | None:
    pose = (state or {}).get(f"{prefix}ee_pose")
    return [float(v) for v in pose] if isinstance(pose, list) and len(pose) == 7 else None


def commanded_poses(view: EpisodeView) -> dict[str, list[tuple[int, list[float], float]]]:
    """Per arm, (step, commanded EE pose, gripper target) for every executed row.

    Rebuilt as the executor accumulates a chunk (instructions: start from the latest observed pose;
    ``p += d``, ``q = exp(r) ⊗ q``); each pose is stamped with the step at which it should be reached,
    so it lines up with the pose measured at that step.
    """
    from .geometry import accumulate_pose

    prefixes = state_prefixes(view.spec, view.arms)
    width = len(ARM_COLUMNS)
    out: dict[str, list[tuple[int, list[float], float]]] = {arm: [] for arm in view.arms}
    for call in view.calls:
        req = call.request
        receipt = next((r for k, r in call.receipts if k == "execution" and r.get("executed_steps")), None)
        if req is None or receipt is None or not call.actions:
            continue
        current = next((i for i in req.live if i.current), None)
        start = int(receipt["executed_step_interval"][0])
        for a, arm in enumerate(view.arms):
            pose = _pose(current.state if current else None, prefixes[arm])
            if pose is None:
                continue
            for i, row in enumerate(call.actions[: int(receipt["executed_steps"])]):
                seg = row[a * width:(a + 1) * width]
                pose = [float(v) for v in accumulate_pose(pose, seg[:6])]
                out[arm].append((start + i + 1, pose, float(seg[6])))
    return out


def export_rerun(run_dir: str | os.PathLike, key: str, out: str | os.PathLike | None = None) -> Path:
    """Write ``episodes/<key>/episode.rrd``: camera streams, commanded vs measured EE poses per arm,
    gripper targets, score and stages, and the model transcript on one ``step`` timeline."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise ImportError("the Rerun export needs rerun-sdk; install the extra: "
                          "pip install 'roboicl[rerun]'") from exc
    import numpy as np
    from PIL import Image  # a dependency of rerun-sdk

    run_dir = check_run_dir(run_dir)
    if not (run_dir / "episodes" / key).is_dir():
        known = ", ".join(sorted(p.name for p in (run_dir / "episodes").glob("*") if p.is_dir())) or "none"
        raise ValueError(f"{key!r} is not an episode of {run_dir}; episodes: {known}.")
    rows = {r.get("key"): r for r in read_jsonl(run_dir / "results.jsonl")}
    view = load_episode(run_dir, key, rows.get(key))
    first = next((c.request for c in view.calls if c.request is not None), None)
    if first is None:
        raise ValueError(f"episode {key!r} has no stored requests to export.")
    out = Path(out) if out is not None else view.dir / "episode.rrd"
    tiles = camera_tiles(view.spec)
    prefixes = state_prefixes(view.spec, view.arms)

    rec = rr.RecordingStream("roboicl", recording_id=f"{run_dir.resolve().name}/{key}")
    rec.save(out)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("transcript/instructions", rr.TextDocument(first.instructions), static=True)

    observed: dict[int, Item] = {}
    for call in view.calls:
        for it in call.request.live if call.request is not None else ():
            if it.kind == "obs" and it.step is not None:
                observed.setdefault(it.step, it)
    paths: dict[str, list[list[float]]] = {arm: [] for arm in view.arms}
    for step in sorted(observed):
        it = observed[step]
        rec.set_time("step", sequence=step)
        blob = run_dir / "blobs" / f"{it.sha256}.jpg"
        if blob.exists():
            if tiles:
                pixels = np.asarray(Image.open(blob).convert("RGB"))
                for name, x0, x1 in tiles:
                    rec.log(f"cameras/{name}", rr.Image(pixels[:, x0:x1]).compress(jpeg_quality=90))
            else:
                rec.log("cameras/image", rr.EncodedImage(path=blob))
        for arm in view.arms:
            pose = _pose(it.state, prefixes[arm])
            if pose is None:
                continue
            paths[arm].append(pose[:3])
            rec.log(f"world/{arm}/measured", rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose),
                                                            axis_length=0.05))
            rec.log(f"world/{arm}/measured_path", rr.LineStrips3D([paths[arm]], colors=[[53, 114, 176]]))
            for i, axis in enumerate("xyz"):
                rec.log(f"pose/{arm}/{axis}/measured", rr.Scalars(pose[i]))

    for arm, entries in commanded_poses(view).items():
        trail: list[list[float]] = []
        for step, pose, grip in entries:
            rec.set_time("step", sequence=step)
            trail.append(pose[:3])
            rec.log(f"world/{arm}/commanded", rr.Transform3D(translation=pose[:3], quaternion=_xyzw(pose),
                                                             axis_length=0.03))
            rec.log(f"world/{arm}/commanded_path", rr.LineStrips3D([trail], colors=[[209, 73, 91]]))
            for i, axis in enumerate("xyz"):
                rec.log(f"pose/{arm}/{axis}/commanded", rr.Scalars(pose[i]))
            rec.log(f"gripper/{arm}/target", rr.Scalars(grip))

    reached: set[str] = set()
    for p in view.progress:
        rec.set_time("step", sequence=int(p.get("step", 0)))
        rec.log("score", rr.Scalars(float(p.get("score", 0))))
        for stage in p.get("stages") or []:
            if stage not in reached:
                reached.add(stage)
                rec.log("score/stages", rr.TextLog(f"stage reached: {stage} (score {p.get('score')})"))

    for call in view.calls:
        if call.request is None:
            continue
        rec.set_time("step", sequence=call.request.step)
        usage = (call.reply or {}).get("usage") or {}
        rec.log("transcript/request", rr.TextLog(
            f"call {call.index}: request at step {call.request.step}, {call.request.image_count} images, "
            f"{usage.get('input_tokens', 0)} tokens in ({usage.get('cached_input_tokens', 0)} cached)"))
        error = (call.reply or {}).get("error") or call.arguments_error
        said = f"note: {call.note}" if call.note else f"error: {error}"
        rec.log("transcript/reply", rr.TextLog(f"call {call.index}: {said}",
                                               level="INFO" if call.actions else "WARN"))
        for kind, r in call.receipts:
            text = (f"call {call.index}: {KIND_LABELS.get(kind, kind)}, {r.get('executed_steps', 0)} of "
                    f"{r.get('predicted_steps', '-')} rows executed")
            if r.get("error"):
                text += f" ({r['error']})"
            rec.log("transcript/receipt", rr.TextLog(text, level="INFO" if r.get("executed_steps") else "WARN"))
        rec.log("transcript/act", rr.TextDocument(
            "```json\n" + json.dumps({"actions": call.actions, "execution_note": call.note,
                                      "receipts": [r for _, r in call.receipts]}, indent=1) + "\n```",
            media_type="text/markdown"))
    rec.flush(blocking=True)
    rec.disconnect()
    return out


def _xyzw(pose: Sequence[float]) -> list[float]:
    w, x, y, z = pose[3:7]  # the harness writes [w, x, y, z]; Rerun takes [x, y, z, w]
    return [x, y, z, w]


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m roboicl_core view",
        description="Write a static HTML viewer (viewer.html) into a run directory, optionally serve it.")
    p.add_argument("run_dir", help="a run directory (runs/... or multirun/.../N)")
    p.add_argument("--serve", action="store_true", help="serve the run directory on 127.0.0.1")
    p.add_argument("--port", type=int, default=8765, help="port for --serve (default 8765; 0 picks one)")
    p.add_argument("--force", action="store_true", help="rebuild every episode page, even unchanged ones")
    p.add_argument("--rerun", metavar="EPISODE", help="also export EPISODE (a key under episodes/) as a "
                   "Rerun .rrd recording (needs the 'rerun' extra)")
    return p


def main(run_dir: str | None, args: Sequence[str] = ()) -> int:
    """``python -m roboicl_core view RUN_DIR [--serve] [--port N] [--force] [--rerun EPISODE]``."""
    argv = [a for a in [run_dir or "", *args] if a != ""]
    opts = _parser().parse_args(argv)
    try:
        index = write_report(opts.run_dir, force=opts.force)
    except ValueError as exc:
        print(f"roboicl: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {index}")
    if opts.rerun:
        try:
            out = export_rerun(opts.run_dir, opts.rerun)
        except (ImportError, ValueError) as exc:
            print(f"roboicl: error: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {out}")
    if opts.serve:
        try:
            server = serve(opts.run_dir, opts.port)
        except OSError as exc:
            print(f"roboicl: error: cannot listen on 127.0.0.1:{opts.port} ({exc.strerror}); "
                  "pick another with --port N (0 picks a free one).", file=sys.stderr)
            return 2
        host, port = server.server_address[:2]
        print(f"serving http://{host}:{port}/{PAGE} (Ctrl-C to stop)")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
    return 0
