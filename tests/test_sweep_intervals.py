"""The sweep page's 95 % intervals (Wilson for success rate, Student t for mean score), computed once
in ``sweep`` and drawn per task over the sweep points."""

from __future__ import annotations

import math
import re

import pytest

from roboicl_core.artifacts import append_jsonl
from roboicl_core.sweep import Z95, comparison_html, gather, mean_interval, task_intervals, wilson_interval
from tests.test_report import row


def test_wilson_interval_matches_the_published_values():
    # Newcombe (1998), Table I: 81/263 and 15/148, and the boundary cases 0/20 and 20/20.
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert wilson_interval(15, 148) == pytest.approx((0.0624, 0.1605), abs=1e-4)
    lo, hi = wilson_interval(0, 20)
    assert lo == 0 and hi == pytest.approx(0.1611, abs=1e-4)
    lo, hi = wilson_interval(20, 20)
    assert hi == 1 and lo == pytest.approx(0.8389, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)  # no trials: nothing is known
    assert Z95 == pytest.approx(1.959964, abs=1e-6)


def test_the_mean_interval_is_student_t_with_n_minus_one_degrees_of_freedom_clipped_to_the_score_range():
    lo, hi = mean_interval([1.0, 2.0, 3.0], bounds=(-math.inf, math.inf))
    half = 4.302652729911275 * 1.0 / math.sqrt(3)  # t(0.975, 2) · s / √n
    assert (lo, hi) == pytest.approx((2 - half, 2 + half))
    assert mean_interval([1.0, 2.0, 3.0]) == pytest.approx((0.0, 2 + half))  # clipped at 0
    assert mean_interval([100.0, 50.0]) == pytest.approx((0.0, 100.0))  # t(0.975, 1) = 12.7: wide
    assert mean_interval([70.0, 70.0, 70.0]) == (70.0, 70.0)
    assert mean_interval([40.0]) is None and mean_interval([]) is None


def test_task_intervals_group_episodes_by_task():
    episodes = [row("lift", "Open", 0, 100), row("lift", "Open", 1, 50), row("lift", "Open", 2, 100),
                row("door", "Long-Horizon", 0, 0)]
    stats = task_intervals(episodes)
    assert list(stats) == ["door", "lift"]
    lift = stats["lift"]
    assert lift["episodes"] == 3 and lift["mean_score"] == pytest.approx(250 / 3)
    assert lift["success_rate"] == pytest.approx(2 / 3)
    assert lift["success_ci95"] == pytest.approx(list(wilson_interval(2, 3)))
    assert lift["score_ci95"] == pytest.approx(list(mean_interval([100.0, 50.0, 100.0]) or ()))
    assert stats["door"]["score_ci95"] is None and stats["door"]["success_ci95"] == pytest.approx([0, 0.7935], abs=1e-4)


def test_the_sweep_page_draws_one_chart_per_task_with_an_interval_per_sweep_point(tmp_path):
    jobs = (("memory=anchored", 0, [100, 50, 100]), ("memory=first_recent", 1, [0, 50, 100]))
    for name, num, scores in jobs:
        job = tmp_path / name
        for layout, score in enumerate(scores):
            append_jsonl(job / "results.jsonl", row("lift", "Open", layout, score))
            append_jsonl(job / "results.jsonl", row("door", "Long-Horizon", layout, 0))
        (job / ".hydra").mkdir()
        (job / ".hydra" / "hydra.yaml").write_text(f"hydra:\n  job:\n    num: {num}\n")
        (job / ".hydra" / "overrides.yaml").write_text(f"- {name}\n")
    rows = gather(tmp_path)
    assert [r["task_intervals"]["lift"]["episodes"] for r in rows] == [3, 3]
    page = comparison_html(rows, {r["job"]: f"{r['job']}/viewer.html" for r in rows})
    charts = re.findall(r'<svg class="chart" id="sweep-task-\d+".*?</svg>', page)
    assert len(charts) == 2 and "door" in charts[0] and "lift" in charts[1]
    lift = charts[1]
    # Per sweep point: one mean-score and one success point, each with its interval bar and caps.
    assert lift.count("<circle") == 2 * 2 + 2  # + the two legend dots
    assert lift.count('<g class="ci">') == 4 and lift.count("<line") >= 4 * 3
    assert "memory=anchored" in lift and "memory=first_recent" in lift
    lo, hi = wilson_interval(2, 3)
    assert f"success %, Wilson interval at memory=anchored: 66.7 (95 % interval {100 * lo:.1f}–{100 * hi:.1f})" in lift
    assert '<a href="memory=anchored/viewer.html">memory=anchored</a>' in page
