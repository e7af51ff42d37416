"""The HTML pages (run index and one page per episode) and writing them next to the run's files."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence

# --------------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------------
from importlib.resources import files as _files
from pathlib import Path
from typing import Any

from ..artifacts import atomic_write_text, read_jsonl
from ..report import summarise
from .plots import act_plot, score_strip
from .read import KIND_LABELS, PAGE, CallView, EpisodeView, Item, _read_json, check_run_dir, episode_keys, esc, load_episode

#: The pages' stylesheet and script (package data, inlined into every page so it opens from disk).
CSS = _files(__package__).joinpath("static/viewer.css").read_text(encoding="utf-8")
# Marks each image once it loaded (or failed), for the reader and for the headless-browser test, and
# opens a clicked image full size; registered before any image so no load event is missed.
SCRIPT = _files(__package__).joinpath("static/viewer.js").read_text(encoding="utf-8")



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
        shots: set[Any] = {r.get("shots") for r in rows}  # ints from results.jsonl
        sub.append("shots " + ", ".join(str(v) for v in sorted(shots)))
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


def _newest_mtime(ep_dir: Path) -> float:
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
    if not force and page.exists() and page.stat().st_mtime >= _newest_mtime(page.parent):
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
    for key in keys:
        if (run_dir / "episodes" / key).is_dir():
            write_episode_page(run_dir, key, by_key.get(key), force=force)
    index = run_dir / PAGE
    atomic_write_text(index, index_html(run_dir, rows, [k for k in keys if (run_dir / "episodes" / k).is_dir()
                                                        or k in by_key]))
    return index
