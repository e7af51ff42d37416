"""The episode's whole-run charts and the per-call timelines, built from what the episode files hold.

Measured end-effector pose, joints and gripper come from the robot state each request carried (one
sample per decision point); the commanded pose is rebuilt from the executed rows of each act call as
the executor accumulates them (one sample per executed step); tracking errors are the receipts'.
Commanded joint targets (the IK solutions) are not recorded anywhere, so joints are measured only.
Latency, tokens and cost are each reply's ``usage``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .plots import AXIS_COLORS, PALETTE, Series, call_bars, line_chart
from .read import CallView, EpisodeView, commanded_poses, measured

#: The measured series' colour; the commanded one is drawn over it, dashed, in the axis colour.
MEASURED = "#9aa3ad"


@dataclass
class ArmCharts:
    """One arm's charts (SVG markup) on the episode page."""

    arm: str
    pose: list[str]
    joints: str | None


def _angle_deg(q: Sequence[float], q0: Sequence[float]) -> float:
    from ..geometry import orientation_error

    return math.degrees(orientation_error(q, q0))


def arm_charts(view: EpisodeView) -> list[ArmCharts]:
    """Per arm: x, y, z and orientation (commanded vs measured), the top-view path, the gripper,
    the receipts' tracking error, and the measured joints."""
    meas, cmd = measured(view), commanded_poses(view)
    out = []
    for arm in view.arms:
        m = [s for s in meas.get(arm, []) if s.pose is not None]
        c = cmd.get(arm, [])
        slug = arm.replace(" ", "_")
        pose: list[str] = []
        if m:
            for i, axis in enumerate("xyz"):
                pose.append(line_chart(f"{axis} (m)", [
                    Series("measured", [(s.step, s.pose[i]) for s in m if s.pose], MEASURED),
                    Series("commanded", [(s, p[i]) for s, p, _ in c], AXIS_COLORS[i], "dashed")],
                    chart_id=f"ee-{axis}-{slug}"))
            q0 = m[0].pose[3:7] if m[0].pose else [1.0, 0.0, 0.0, 0.0]
            pose.append(line_chart("rotation from the start (deg)", [
                Series("measured", [(s.step, _angle_deg(s.pose[3:7], q0)) for s in m if s.pose], MEASURED),
                Series("commanded", [(s, _angle_deg(p[3:7], q0)) for s, p, _ in c], "#6b4fa0", "dashed")],
                chart_id=f"ee-rot-{slug}"))
            pose.append(line_chart("path, top view (x–y, m)", [
                Series("measured", [(s.pose[0], s.pose[1]) for s in m if s.pose], MEASURED),
                Series("commanded", [(p[0], p[1]) for _, p, _ in c], "#d1495b", "dashed")],
                chart_id=f"ee-path-{slug}", xlabel="x", equal=True))
        grip_m = [(s.step, s.gripper) for s in meas.get(arm, []) if s.gripper is not None]
        if c or grip_m:
            pose.append(line_chart("gripper", [
                Series("measured", grip_m, MEASURED),
                Series("target", [(s, g) for s, _, g in c], "#6b4fa0", "dashed")], chart_id=f"gripper-{slug}"))
        track = [(float(r["executed_step_interval"][1]), 1000 * float(t[arm].get("position_error_m", 0)),
                  math.degrees(float(t[arm].get("orientation_error_rad", 0))))
                 for call in view.calls for k, r in call.receipts
                 if k == "execution" and isinstance(t := r.get("latest_tracking"), dict) and isinstance(t.get(arm), dict)
                 and isinstance(r.get("executed_step_interval"), list)]
        if track:
            pose.append(line_chart("tracking error at chunk end", [
                Series("position mm", [(s, mm) for s, mm, _ in track], "#3572b0", "dots"),
                Series("orientation deg", [(s, deg) for s, _, deg in track], "#e08e0b", "dots")],
                chart_id=f"tracking-{slug}", from_zero=True))
        joints = [s for s in meas.get(arm, []) if s.joints]
        chart = None
        if joints:
            dof = max(len(s.joints or []) for s in joints)
            chart = line_chart("joint positions, measured (rad)", [
                Series(f"j{j + 1}", [(s.step, s.joints[j]) for s in joints if s.joints and len(s.joints) > j],
                       PALETTE[j % len(PALETTE)]) for j in range(dof)], chart_id=f"joints-{slug}", w=620, h=200)
        out.append(ArmCharts(arm, pose, chart))
    return out


def _usage(call: CallView) -> dict[str, float | None]:
    u = (call.reply or {}).get("usage") or {}

    def num(key: str) -> float | None:
        v = u.get(key)
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

    return {k: num(k) for k in ("latency_s", "input_tokens", "cached_input_tokens", "output_tokens", "cost_usd")}


def call_timelines(view: EpisodeView) -> list[str]:
    """Latency, tokens in (cached / not), tokens out, and cost (per call and cumulative) per model call."""
    calls = [(c, _usage(c)) for c in view.calls if c.reply is not None]
    if not calls:
        return []
    out = [call_bars("latency", [(c.index, [(u["latency_s"] or 0.0, f"k-{c.kind}")],
                                  f"call {c.index}: {u['latency_s'] or 0:.3f} s, {c.kind}") for c, u in calls],
                     chart_id="calls-latency", unit="seconds",
                     legend=[("executed", "k-execution"), ("refused", "k-invalid"), ("no act call", "k-no_call"),
                             ("hold", "k-safety_hold")])]

    def tokens(c: CallView, u: dict[str, float | None]) -> tuple[int, list[tuple[float, str]], str]:
        total, cached = u["input_tokens"] or 0.0, u["cached_input_tokens"] or 0.0
        return (c.index, [(cached, "cached"), (max(0.0, total - cached), "uncached")],
                f"call {c.index}: {total:,.0f} tokens in, {cached:,.0f} cached")

    out.append(call_bars("tokens in", [tokens(c, u) for c, u in calls], chart_id="calls-tokens", unit="input tokens",
                         legend=[("cached", "cached"), ("not cached", "uncached")]))
    out.append(call_bars("tokens out", [(c.index, [(u["output_tokens"] or 0.0, "outtok")],
                                         f"call {c.index}: {u['output_tokens'] or 0:,.0f} tokens out") for c, u in calls],
                         chart_id="calls-tokens-out", unit="output tokens"))
    costs = [(c.index, u["cost_usd"]) for c, u in calls]
    known = [(i, v) for i, v in costs if v is not None]
    if known:
        out.append(call_bars("cost", [(i, [(v, "costbar")], f"call {i}: {v:.6f} USD") for i, v in known],
                             chart_id="calls-cost-per-call", unit="USD"))
        running, cumulative = 0.0, []
        for i, v in known:
            running += v
            cumulative.append((float(i), running))
        out.append(line_chart("cost, cumulative (USD)", [Series("cumulative", cumulative, "#c0392b")],
                              chart_id="calls-cost", w=540, h=150, xlabel="call", from_zero=True))
    else:
        out.append('<div class="chart-note" id="calls-cost">cost: the model reported none (cost_usd is null in '
                   'every reply; the scripted model and unpriced providers have no price)</div>')
    return out
