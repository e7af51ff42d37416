"""Small SVG plots: the act matrix per arm and the privileged score strip."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from ..types import ARM_ACTION_COLUMNS, ARM_ACTION_WIDTH
from .read import KIND_LABELS, EpisodeView, esc

# --------------------------------------------------------------------------------------------------
# Small SVG plots
# --------------------------------------------------------------------------------------------------

AXIS_COLORS = ("#d1495b", "#3b9b5a", "#3572b0")  # x, y, z as the red/green/blue axes convention


def _nice_limit(values: Iterable[float], floor: float) -> float:
    m = max((abs(v) for v in values if math.isfinite(v)), default=0.0)
    m = max(m, floor)
    exp: float = 10 ** math.floor(math.log10(m))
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
    x: Callable[[float], float] = (lambda i: left + (pw * i / (n - 1) if n > 1 else pw / 2))
    y: Callable[[float], float] = (lambda v: top + ph * (hi - max(lo, min(hi, v))) / ((hi - lo) or 1.0))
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
    width = ARM_ACTION_WIDTH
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
            _panel("translation mm", trans, AXIS_COLORS, ARM_ACTION_COLUMNS[0:3], (-tmax, tmax), executed,
                   1000 * bounds[0] if bounds else None),
            _panel("rotation mrad", rot, AXIS_COLORS, ARM_ACTION_COLUMNS[3:6], (-rmax, rmax), executed,
                   1000 * bounds[1] if bounds else None),
            _panel("gripper", [cols[6]], ("#6b4fa0",), ARM_ACTION_COLUMNS[6:], (0.0, 1.0), executed, w=112),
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
    x: Callable[[float], float] = (lambda s: left + pw * s / xmax)
    y: Callable[[float], float] = (lambda v: top + ph * (1 - v / 100))
    out = [f'<svg class="strip" viewBox="0 0 {w} {h}" role="img" aria-label="score over steps">']
    out.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" class="frame"/>')
    v: float  # the grid's values here, then each progress record's score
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
# Charts over a whole episode (steps or calls), of two runs, and of a sweep
# --------------------------------------------------------------------------------------------------

#: Colours for series that are not x/y/z (joints, runs, sweep series), distinguishable side by side.
PALETTE = ("#3572b0", "#d1495b", "#3b9b5a", "#e08e0b", "#6b4fa0", "#1d232b", "#8c564b", "#17becf")


@dataclass
class Series:
    """One line of a chart: (x, y) points, drawn ``solid``, ``dashed`` (commanded) or as ``dots``."""

    name: str
    points: Sequence[tuple[float, float]]
    color: str
    style: str = "solid"


def _tick(v: float) -> str:
    """A tick label: three significant digits, and 0 for what rounds to it against the axis."""
    if abs(v) >= 1e4:
        return f"{v / 1e6:.3g}M" if abs(v) >= 1e6 else f"{v / 1e3:.3g}k"
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    if abs(v) < 1e-9:
        return "0"
    return f"{v:.1e}" if abs(v) < 0.01 else f"{v:.3g}"


def _ticks(lo: float, hi: float) -> list[float]:
    return [lo, (lo + hi) / 2, hi] if hi > lo else [lo]


def _span(values: Iterable[float], pad: float = 0.06) -> tuple[float, float]:
    vs = [v for v in values if math.isfinite(v)]
    if not vs:
        return 0.0, 1.0
    lo, hi = min(vs), max(vs)
    if hi - lo < 1e-9:
        d = abs(hi) * 0.05 or 0.5
        return lo - d, hi + d
    d = (hi - lo) * pad
    return lo - d, hi + d


def _frame(chart_id: str, title: str, w: int, h: int, box: tuple[float, float, float, float],
           grid: Iterable[tuple[float, str]]) -> list[str]:
    """A chart's opening: the svg element, the plot frame ``box`` (left, top, width, height) and the
    horizontal grid lines at (pixel y, label)."""
    left, top, pw, ph = box
    out = [f'<svg class="chart" id="{esc(chart_id)}" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img" '
           f'aria-label="{esc(title)}"><title>{esc(title)}</title>',
           f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" class="frame"/>']
    out.extend(f'<line x1="{left}" x2="{left + pw}" y1="{yv:.1f}" y2="{yv:.1f}" class="grid"/>'
               f'<text x="{left - 3}" y="{yv + 3:.1f}" class="tick" text-anchor="end">{label}</text>'
               for yv, label in grid)
    return out


def line_chart(title: str, series: Sequence[Series], *, chart_id: str, w: int = 300, h: int = 160,
               xlabel: str = "step", ylim: tuple[float, float] | None = None,
               xlim: tuple[float, float] | None = None, equal: bool = False, from_zero: bool = False) -> str:
    """A small chart of numeric series with a legend under the title; ``equal`` keeps x and y to one
    scale (a top view of a path); ``from_zero`` starts the y axis at 0 (a running total)."""
    left, right, top, bottom = 44, 8, 30, 22
    pw, ph = w - left - right, h - top - bottom
    xs = [p[0] for s in series for p in s.points]
    ys = [p[1] for s in series for p in s.points]
    x0, x1 = xlim or _span(xs, 0.0)
    y0, y1 = ylim or _span(ys)
    if from_zero and ylim is None:
        y0, y1 = 0.0, max(y1, 1e-9)
    if equal:  # widen the narrower axis so one metre is as long on both
        (x0, x1), (y0, y1) = _span(xs), _span(ys)
        per = max((x1 - x0) / pw, (y1 - y0) / ph)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        x0, x1, y0, y1 = cx - per * pw / 2, cx + per * pw / 2, cy - per * ph / 2, cy + per * ph / 2
    x: Callable[[float], float] = (lambda v: left + pw * (v - x0) / ((x1 - x0) or 1.0))
    y: Callable[[float], float] = (lambda v: top + ph * (y1 - v) / ((y1 - y0) or 1.0))
    out = _frame(chart_id, title, w, h, (left, top, pw, ph), ((y(v), _tick(v)) for v in _ticks(y0, y1)))
    for v, anchor in ((x0, "start"), (x1, "end")):
        out.append(f'<text x="{x(v):.1f}" y="{h - 8}" class="tick" text-anchor="{anchor}">{_tick(v)}</text>')
    out.append(f'<text x="{left + pw / 2:.0f}" y="{h - 8}" class="tick" text-anchor="middle">{esc(xlabel)}</text>')
    for s in series:
        pts = [(x(a), y(b)) for a, b in s.points if math.isfinite(a) and math.isfinite(b)]
        if not pts:
            continue
        tip = f"<title>{esc(s.name)}</title>"
        if s.style != "dots" and len(pts) > 1:
            dash = ' stroke-dasharray="4 3"' if s.style == "dashed" else ""
            width = 1.6 if s.style == "dashed" else 2.4
            out.append(f'<polyline points="{" ".join(f"{a:.1f},{b:.1f}" for a, b in pts)}" fill="none" '
                       f'stroke="{s.color}" stroke-width="{width}"{dash} class="series">{tip}</polyline>')
        if s.style == "dots" or len(pts) == 1 or (s.style == "solid" and len(pts) <= 60):
            out.extend(f'<circle cx="{a:.1f}" cy="{b:.1f}" r="2" fill="{s.color}">{tip}</circle>' for a, b in pts)
    out.append(f'<text x="{left}" y="11" class="ptitle">{esc(title)}</text>')
    lx: float = left
    for s in series:  # the legend: a short stroke in the series' style, then its name
        dash = ' stroke-dasharray="4 3"' if s.style == "dashed" else ""
        out.append(f'<line x1="{lx}" x2="{lx + 14}" y1="21" y2="21" stroke="{s.color}" stroke-width="2"{dash}/>'
                   f'<text x="{lx + 17}" y="24" class="tick">{esc(s.name)}</text>')
        lx += 26 + 6.2 * len(s.name)
    out.append("</svg>")
    return "".join(out)


def call_bars(title: str, bars: Sequence[tuple[int, Sequence[tuple[float, str]], str]], *, chart_id: str,
              unit: str, w: int = 540, h: int = 150, legend: Sequence[tuple[str, str]] = ()) -> str:
    """One (stacked) bar per model call, linking to its card: ``(call, [(value, css class)], tooltip)``."""
    left, right, top, bottom = 50, 8, 30, 22
    pw, ph = w - left - right, h - top - bottom
    hi = _nice_limit((sum(v for v, _ in segs) for _, segs, _ in bars), 1e-9)
    n = max((i for i, _, _ in bars), default=0) + 1
    bw = pw / n
    out = _frame(chart_id, title, w, h, (left, top, pw, ph),
                 ((top + ph * (1 - v / hi), _tick(v)) for v in (hi / 2, hi)))
    for i, segs, tip in bars:
        base: float = top + ph
        parts = []
        for v, cls in segs:
            bh = ph * v / hi
            base -= bh
            parts.append(f'<rect x="{left + i * bw + 0.12 * bw:.1f}" y="{base:.1f}" width="{0.76 * bw:.1f}" '
                         f'height="{bh:.1f}" class="{cls}"/>')
        out.append(f'<a href="#call-{i}" class="bar" data-call="{i}"><title>{esc(tip)}</title>{"".join(parts)}</a>')
    out.append(f'<text x="{left}" y="11" class="ptitle">{esc(title)}</text>')
    lx: float = left
    for name, cls in legend:
        out.append(f'<rect x="{lx}" y="16" width="10" height="8" class="{cls}"/>'
                   f'<text x="{lx + 13}" y="24" class="tick">{esc(name)}</text>')
        lx += 24 + 6.2 * len(name)
    out.append(f'<text x="{left}" y="{h - 8}" class="tick">call 0</text>'
               f'<text x="{left + pw}" y="{h - 8}" class="tick" text-anchor="end">call {n - 1}</text>'
               f'<text x="{left + pw / 2:.0f}" y="{h - 8}" class="tick" text-anchor="middle">{esc(unit)} per call</text>')
    out.append("</svg>")
    return "".join(out)


def interval_chart(title: str, labels: Sequence[str],
                   series: Sequence[tuple[str, str, Sequence[tuple[float, float | None, float | None] | None]]], *,
                   chart_id: str, w: int = 460, h: int = 230, ylim: tuple[float, float] = (0.0, 100.0)) -> str:
    """Points with 95 % interval bars over categorical sweep points: ``(name, colour, [(value, lo, hi)])``;
    ``lo``/``hi`` ``None``: a point without an interval."""
    left, right, top, bottom = 40, 10, 30, 46
    pw, ph = w - left - right, h - top - bottom
    lo, hi = ylim
    y: Callable[[float], float] = (lambda v: top + ph * (hi - max(lo, min(hi, v))) / (hi - lo))
    n = max(1, len(labels))
    slot = pw / n
    out = _frame(chart_id, title, w, h, (left, top, pw, ph), ((y(v), _tick(v)) for v in _ticks(lo, hi)))
    for j, label in enumerate(labels):
        cx = left + slot * (j + 0.5)
        short = label if len(label) <= 2 + int(slot / 6) else label[: 1 + int(slot / 6)] + "…"
        out.append(f'<text x="{cx:.1f}" y="{top + ph + 13}" class="tick" text-anchor="middle">{esc(short)}'
                   f'<title>{esc(label)}</title></text>')
    k = len(series)
    for s_i, (name, color, values) in enumerate(series):
        for j, point in enumerate(values):
            if point is None:
                continue
            mean, a, b = point
            cx = left + slot * (j + 0.5) + (s_i - (k - 1) / 2) * min(14.0, slot / (k + 1))
            bars = ""
            if a is None or b is None:
                tip = f"{name} at {labels[j]}: {mean:.1f} (one episode: no interval)"
            else:
                tip = f"{name} at {labels[j]}: {mean:.1f} (95 % interval {a:.1f}–{b:.1f})"
                bars = (f'<line x1="{cx:.1f}" x2="{cx:.1f}" y1="{y(a):.1f}" y2="{y(b):.1f}" stroke="{color}" '
                        f'stroke-width="1.5"/><line x1="{cx - 4:.1f}" x2="{cx + 4:.1f}" y1="{y(a):.1f}" '
                        f'y2="{y(a):.1f}" stroke="{color}"/><line x1="{cx - 4:.1f}" x2="{cx + 4:.1f}" '
                        f'y1="{y(b):.1f}" y2="{y(b):.1f}" stroke="{color}"/>')
            out.append(f'<g class="ci"><title>{esc(tip)}</title>{bars}'
                       f'<circle cx="{cx:.1f}" cy="{y(mean):.1f}" r="3.2" fill="{color}"/></g>')
    out.append(f'<text x="{left}" y="11" class="ptitle">{esc(title)}</text>')
    lx: float = left
    for name, color, _ in series:
        out.append(f'<circle cx="{lx + 4}" cy="20" r="3.2" fill="{color}"/>'
                   f'<text x="{lx + 11}" y="24" class="tick">{esc(name)}</text>')
        lx += 24 + 6.2 * len(name)
    out.append(f'<text x="{left + pw / 2:.0f}" y="{h - 6}" class="tick" text-anchor="middle">sweep point '
               f'(bars: 95 % interval)</text></svg>')
    return "".join(out)
