"""Small SVG plots: the act matrix per arm and the privileged score strip."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

from .read import ARM_COLUMNS, KIND_LABELS, EpisodeView, esc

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
