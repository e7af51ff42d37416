"""Reports: Overall is the unweighted mean of task means; summaries rebuild from files alone."""

from __future__ import annotations

import json

from roboicl_core.artifacts import append_jsonl, atomic_write_json, read_jsonl
from roboicl_core.report import summarise, write_reports
from roboicl_core.secrets import scrub
from roboicl_core.sweep import write_comparison


def row(task, category, layout, score, **kw):
    base = dict(key=f"{task}-{layout}", task=task, category=category, layout=layout, seed=0, shots=0,
                blocks_per_demo=0, memory_slots=25, memory="anchored", gate="none", model="scripted",
                privileged=True, score=score, stages=[], success=score == 100, steps=10, step_limit=100,
                horizon=5, model_calls=2, executed_chunks=2, rejected_calls=0, safety_holds=0,
                tokens_in=1000, tokens_cached=500, tokens_out=10, tokens_estimated=True,
                cache_hit_rate=0.5, cost_usd=None, api_seconds=0.1, wall_seconds=1.0,
                cache_hit_per_call=[0.0, 0.9], images_per_request=[1, 3], max_images_per_request=3)
    base.update(kw)
    return base


def test_overall_is_the_mean_of_task_means_not_of_episodes():
    rows = [row("a", "Open", 0, 100), row("a", "Open", 1, 100), row("a", "Open", 2, 100),
            row("b", "Memory", 0, 0)]
    s = summarise(rows)
    assert s["tasks"]["a"]["mean_score"] == 100 and s["tasks"]["b"]["mean_score"] == 0
    assert s["overall"] == 50  # an episode mean would give 75
    assert s["categories"] == {"Open": 100, "Memory": 0}
    assert s["resources"]["cache_hit_rate"] == 0.5


def test_report_rebuilds_from_results_jsonl(tmp_path):
    for r in [row("lift", "Open", 0, 100), row("lift", "Open", 1, 50), row("door", "Long-Horizon", 0, 0)]:
        append_jsonl(tmp_path / "results.jsonl", r)
    with open(tmp_path / "results.jsonl", "a") as fh:
        fh.write('{"torn": ')  # an interrupted append is ignored, not fatal
    summary = write_reports(tmp_path)
    assert summary["overall"] == 37.5
    md = (tmp_path / "summary.md").read_text()
    assert "Overall (unweighted mean of task means): 37.5" in md and "Privileged" in md
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["episodes"]) == 3
    csv_lines = (tmp_path / "results.csv").read_text().splitlines()
    assert csv_lines[0].startswith("task,category,layout") and len(csv_lines) == 4
    for png in ("scores.png", "calls.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_multirun_comparison_gathers_jobs(tmp_path):
    for job, mem, score in (("memory=anchored", "anchored", 80), ("memory=first_recent", "first_recent", 60)):
        append_jsonl(tmp_path / job / "results.jsonl", row("lift", "Open", 0, score, memory=mem))
    rows = write_comparison(tmp_path)
    assert [r["overall"] for r in rows] == [80, 60]
    md = (tmp_path / "comparison.md").read_text()
    assert "memory=anchored" in md and "first_recent" in md


def test_secrets_are_scrubbed(monkeypatch, tmp_path):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test-1234567890abcdef")
    data = {"headers": {"Authorization": "Bearer sk-test-1234567890abcdef"},
            "note": "key sk-test-1234567890abcdef leaked", "api_key": "whatever"}
    clean = scrub(data)
    assert "sk-test-1234567890abcdef" not in json.dumps(clean)
    atomic_write_json(tmp_path / "x.json", data)
    assert "sk-test" not in (tmp_path / "x.json").read_text()
    assert read_jsonl(tmp_path / "missing.jsonl") == []


def test_resource_table_follows_the_paper_columns():
    from roboicl_core.report import hit_rate_by_call, resource_table

    rows = [row("lift", "Open", 0, 100, tokens_in=3_000_000, tokens_cached=2_700_000, tokens_out=40_000,
                model_calls=40, executed_chunks=39, api_seconds=1800, wall_seconds=2400,
                cache_hit_per_call=[0.2, 0.5, 0.8, 0.9, 0.9, 0.9, 0.95]),
            row("lift", "Open", 1, 50, tokens_in=1_000_000, tokens_cached=900_000, tokens_out=20_000,
                model_calls=20, executed_chunks=20, api_seconds=600, wall_seconds=1200,
                cache_hit_per_call=[0.4, 0.9, 0.9, 0.9, 0.9, 0.9, 0.85])]
    (t,) = resource_table(rows)
    assert t["score"] == 75 and t["calls"] == 30 and t["chunks"] == 29.5
    assert abs(t["tokens_m"] - 2.03) < 1e-9
    assert abs(t["cache_hit_pct"] - 90.0) < 1e-9  # token-weighted, not the mean of episode rates
    assert t["api_min"] == 20 and t["wall_min"] == 30
    rates = hit_rate_by_call(rows)
    assert abs(rates["first_call"] - 0.3) < 1e-9 and abs(rates["calls_6_onward"] - 0.9) < 1e-9


def test_atomic_writes_follow_the_umask(tmp_path):
    import os
    import stat

    from roboicl_core.artifacts import atomic_write_text

    umask = os.umask(0o027)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    mode = stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode)
    assert mode == 0o640


def test_report_uses_the_latest_settings_only(tmp_path):
    append_jsonl(tmp_path / "results.jsonl", row("lift", "Open", 0, 0, fingerprint="old"))
    append_jsonl(tmp_path / "results.jsonl", row("lift", "Open", 0, 100, fingerprint="new"))
    assert write_reports(tmp_path, plots=False)["overall"] == 100
    assert len(read_jsonl(tmp_path / "results.jsonl")) == 2  # nothing is deleted


def test_a_sweep_comparison_lists_jobs_in_launch_order_with_the_knobs_that_differ(tmp_path):
    from roboicl_core.sweep import comparison_html, gather

    jobs = (("gate=none,shots=1", 0, ["gate=none", "shots=1"], [100, 50]),
            ("gate=jev,shots=1", 1, ["gate=jev", "shots=1"], [100, 100]))
    for name, num, overrides, scores in reversed(jobs):  # directory names sort the other way
        job = tmp_path / name
        for layout, score in enumerate(scores):
            append_jsonl(job / "results.jsonl", row("lift", "Open", layout, score, cost_usd=0.25))
        (job / ".hydra").mkdir()
        (job / ".hydra" / "hydra.yaml").write_text(f"hydra:\n  job:\n    num: {num}\n")
        (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    rows = gather(tmp_path)
    assert [r["job"] for r in rows] == ["gate=none,shots=1", "gate=jev,shots=1"]  # the baseline first
    assert [r["knobs"] for r in rows] == [{"gate": "none"}, {"gate": "jev"}]  # shots is the same: left out
    assert rows[0]["overall"] == 75 and rows[0]["score_std"] == 25 and rows[0]["success_rate"] == 0.5
    assert rows[1]["cost_usd"] == 0.5 and rows[1]["cached_share"] == 0.5
    md = write_comparison(tmp_path) and (tmp_path / "comparison.md").read_text()
    assert "| gate=none | 0 |" in md and "75.0 ± 25.0" in md and md.index("gate=none") < md.index("gate=jev")
    page = comparison_html(rows, {"gate=jev,shots=1": "gate=jev,shots=1/viewer.html"})
    assert '<a href="gate=jev,shots=1/viewer.html">gate=jev</a>' in page
