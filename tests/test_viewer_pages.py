"""The episode page's whole-episode plots (commanded vs measured pose, joints, per-call latency,
tokens and cost), its calls filter and video seek data, and the page comparing two runs, over the
toy-arm run directory of ``test_viewer``."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from roboicl_core import viewer
from roboicl_core.artifacts import read_jsonl
from tests.test_viewer import KEY, local_refs, run_dir  # noqa: F401 (run_dir is the module's fixture)


def test_commanded_poses_end_where_the_receipts_say_and_measured_states_are_one_per_decision(run_dir):  # noqa: F811
    view = viewer.load_episode(run_dir, KEY)
    by_step = {step: pose for step, pose, _ in viewer.commanded_poses(view)["arm"]}
    executed = [r for c in view.calls for k, r in c.receipts if k == "execution" and r["executed_steps"]]
    assert executed
    for r in executed:
        assert by_step[r["executed_step_interval"][1]] == pytest.approx(r["last_submitted_command"]["ee_pose"], abs=1e-5)
    samples = viewer.measured(view)["arm"]
    steps = sorted({c.request.step for c in view.calls if c.request is not None})
    assert [s.step for s in samples] == steps  # retries from one observation give one sample
    assert all(s.pose is not None and len(s.pose) == 7 and s.joints and s.gripper is not None for s in samples)


def test_each_video_frame_is_a_decision_point_so_a_call_seeks_to_its_observation(run_dir):  # noqa: F811
    import imageio.v3 as iio

    view = viewer.load_episode(run_dir, KEY)
    frames = viewer.video_frame_steps(view)
    assert len(frames) == sum(1 for _ in iio.imiter(run_dir / "episodes" / KEY / "video.mp4"))
    assert frames[0] == 0 and frames == sorted(set(frames))
    assert all(c.request.step in frames for c in view.calls if c.request is not None)


def test_calls_are_flagged_for_the_filter_by_outcome_gate_and_moved_arm(run_dir):  # noqa: F811
    view = viewer.load_episode(run_dir, KEY)
    flags = [viewer.call_flags(c, view.arms) for c in view.calls]
    # The fixture's 2nd reply breaks the bound, its 3rd holds no act call; the rest execute.
    assert [f["group"] for f in flags][:3] == ["executed", "refused", "refused"]
    assert all(f["group"] == "executed" for f in flags[3:])
    assert flags[0]["arms"] == ["arm"] and flags[1]["arms"] == [] and not any(f["gated"] for f in flags)


def test_the_episode_page_holds_the_pose_joint_and_per_call_charts_and_the_filter(run_dir):  # noqa: F811
    page = (viewer.write_report(run_dir, force=True).parent / "episodes" / KEY / viewer.PAGE).read_text()
    for chart in ("ee-x-arm", "ee-y-arm", "ee-z-arm", "ee-rot-arm", "ee-path-arm", "gripper-arm", "tracking-arm",
                  "joints-arm", "calls-latency", "calls-tokens", "calls-tokens-out"):
        svg = re.search(rf'<svg class="chart" id="{chart}".*?</svg>', page)
        assert svg and ("<polyline" in svg.group(0) or "<rect" in svg.group(0) or "<circle" in svg.group(0)), chart
    # Commanded is drawn dashed beside the measured line; the toy model prices nothing: said, not drawn.
    assert 'stroke-dasharray="4 3" class="series"><title>commanded' in page
    assert '<div class="chart-note" id="calls-cost">' in page and "cost_usd is null" in page
    rows = re.findall(r'<tr data-call="(\d+)" data-group="(\w+)"[^>]*data-frame="(\d+)"', page)
    assert [g for _, g, _ in rows][:3] == ["executed", "refused", "refused"]
    assert page.count('<form class="filters">') == 2 and 'value="refused"' in page
    assert re.search(r'<video id="video" data-frames="\d+"', page) and '<button type="button" class="seek"' in page


def test_a_priced_reply_gets_per_call_and_cumulative_cost_charts(run_dir, tmp_path):  # noqa: F811
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    for i, reply in enumerate(sorted((run / "episodes" / KEY / "replies").glob("*.json"))):
        data = json.loads(reply.read_text())
        data["usage"]["cost_usd"] = 0.001 * (i + 1)
        reply.write_text(json.dumps(data))
    page = (run / "episodes" / KEY / viewer.PAGE)
    viewer.write_report(run, force=True)
    html = page.read_text()
    assert re.search(r'<svg class="chart" id="calls-cost-per-call".*?class="costbar"', html)
    cumulative = re.search(r'<svg class="chart" id="calls-cost".*?</svg>', html)
    assert cumulative and "<polyline" in cumulative.group(0)


def _two_runs(source: Path, tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "runs" / "a", tmp_path / "runs" / "b"
    shutil.copytree(source, a)
    shutil.copytree(source, b)
    rows = read_jsonl(b / "results.jsonl")
    rows[0].update(memory="first_recent", score=50.0, success=False)
    (b / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (b / "settings.json").unlink(missing_ok=True)
    return a, b


def test_two_runs_compare_side_by_side_with_the_settings_that_differ_marked(run_dir, tmp_path):  # noqa: F811
    a, b = _two_runs(run_dir, tmp_path)
    assert viewer.main(str(a), [str(b)]) == 0
    page = a / "compare.html"
    html = page.read_text()
    assert re.search(r'<tr class="differs"><td>memory</td><td>anchored</td><td>first_recent</td></tr>', html)
    assert re.search(r'<tr><td>gate</td><td>none</td><td>none</td></tr>', html)
    assert re.search(r'<tr class="differs"><td>score</td><td>100.0</td><td>50.0</td></tr>', html)
    for chart in ("cmp-score-e0", "cmp-ee-x-e0", "cmp-path-e0", "cmp-tokens-e0"):
        svg = re.search(rf'<svg class="chart" id="{chart}".*?</svg>', html)
        assert svg and svg.group(0).count("<polyline") == 2, chart  # one line per run
    refs = [ref for _, ref, _ in local_refs(page)]
    assert f"../b/episodes/{KEY}/video.mp4" in refs and f"episodes/{KEY}/viewer.html" in refs
    assert all((page.parent / ref.split("#")[0]).exists() for ref in refs)
    out = tmp_path / "elsewhere" / "ab.html"
    out.parent.mkdir()
    assert viewer.main(str(a), [str(b), "--out", str(out)]) == 0
    assert all((out.parent / ref.split("#")[0]).exists() for _, ref, _ in local_refs(out))


def test_view_refuses_an_out_without_a_second_run_and_serve_with_two(run_dir, tmp_path, capsys):  # noqa: F811
    a, b = _two_runs(run_dir, tmp_path)
    assert viewer.main(str(a), ["--out", str(tmp_path / "x.html")]) == 2
    assert viewer.main(str(a), [str(b), "--serve"]) == 2
    assert viewer.main(str(a), [str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(line.startswith("roboicl: error: ") for line in err)
    assert "give a second run directory" in err[0] and "take one run directory" in err[1]
