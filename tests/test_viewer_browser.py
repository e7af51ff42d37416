"""Headless Chromium loads the episode page (pose, joint and per-call charts; the calls filter and the
video seek run), the page comparing two runs and the sweep page with its interval charts."""

from __future__ import annotations

import re
import shutil

import pytest

from roboicl_core import viewer
from roboicl_core.sweep import write_comparison
from tests.test_viewer import KEY, chromium, chromium_binary, run_dir  # noqa: F401 (run_dir is a fixture)
from tests.test_viewer_pages import _two_runs

pytestmark = [pytest.mark.slow, pytest.mark.skipif(chromium_binary() is None, reason="Chromium is not installed "
                                                   "(apt-get install chromium); .ci/run installs it")]

#: Appended to a copy of the episode page: untick "executed" in the calls filter, then press the 2nd
#: seek button, and write what the page then shows into <body data-*> for --dump-dom to return.
PROBE = """<script>
window.addEventListener('load',function(){var r=document.body.dataset;
var box=document.querySelector('form.filters [name=group][value=executed]');box.checked=false;
box.dispatchEvent(new Event('change',{bubbles:true}));
r.cards=document.querySelectorAll('section.call:not([hidden])').length;
r.rows=document.querySelectorAll('#calls tr[data-group]:not([hidden])').length;
r.count=document.querySelector('form.filters .count').textContent;
var v=document.getElementById('video');v.addEventListener('seeked',function(){r.seeked=v.currentTime.toFixed(3);
r.duration=v.duration;r.playing=Array.from(document.querySelectorAll('.now-playing')).map(function(e){
return e.dataset.call}).join(' ')});document.querySelectorAll('#calls button.seek')[1].click()});
</script></body>"""


def _svg_ids(dom: str) -> set[str]:
    return set(re.findall(r'<svg class="chart" id="([^"]+)"', dom))


def test_the_episode_page_draws_its_charts_filters_calls_and_seeks_the_video(run_dir, tmp_path):  # noqa: F811
    viewer.write_report(run_dir, force=True)
    page = run_dir / "episodes" / KEY / viewer.PAGE
    dom, console = chromium(page.as_uri(), tmp_path, "--dump-dom")
    assert console == []
    assert {"ee-x-arm", "ee-z-arm", "ee-rot-arm", "ee-path-arm", "gripper-arm", "joints-arm", "calls-latency",
            "calls-tokens", "calls-tokens-out"} <= _svg_ids(dom)
    joints = re.search(r'<svg class="chart" id="joints-arm".*?</svg>', dom)
    assert joints and joints.group(0).count("<polyline") >= 2  # one line per joint

    probe = page.with_name("probe.html")
    probe.write_text(page.read_text().replace("</body>", PROBE, 1))
    for _ in range(3):  # the video's metadata loads on real time, not the page's virtual time: on a busy
        dom, console = chromium(probe.as_uri(), tmp_path, "--dump-dom")  # machine the dump may come first
        assert console == []
        body = dict(re.findall(r'data-(\w+)="([^"]*)"', re.search(r"<body[^>]*>", dom).group(0)))
        if "seeked" in body:
            break
    assert "seeked" in body, body
    view = viewer.load_episode(run_dir, KEY)
    refused = sum(1 for c in view.calls if viewer.call_flags(c, view.arms)["group"] == "refused")
    assert body["cards"] == body["rows"] == str(refused) and body["count"] == f"{refused} of {len(view.calls)} shown"
    frames = len(viewer.video_frame_steps(view))
    # The 2nd call answered the observation in frame 1: the middle of that frame, and its row is marked.
    assert float(body["seeked"]) == pytest.approx(1.5 * float(body["duration"]) / frames, abs=1e-3)
    assert "1" in body["playing"].split()

    shot = tmp_path / "episode.png"
    chromium(page.as_uri(), tmp_path, f"--screenshot={shot}")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


def test_the_compare_page_loads_both_runs_charts_and_videos(run_dir, tmp_path):  # noqa: F811
    a, b = _two_runs(run_dir, tmp_path)
    page = viewer.write_compare(a, b)
    dom, console = chromium(page.as_uri(), tmp_path, "--dump-dom")
    assert console == []
    assert {"cmp-score-e0", "cmp-ee-x-e0", "cmp-ee-y-e0", "cmp-ee-z-e0", "cmp-path-e0", "cmp-tokens-e0"} <= _svg_ids(dom)
    assert len(re.findall(r"<video [^>]*src=\"[^\"]+video.mp4\"", dom)) == 2
    assert '<tr class="differs"><td>memory</td>' in dom


def test_the_sweep_page_draws_a_chart_per_task_with_intervals(run_dir, tmp_path):  # noqa: F811
    sweep = tmp_path / "sweep"
    for name in ("memory=anchored", "memory=first_recent"):
        shutil.copytree(run_dir, sweep / name)
    write_comparison(sweep, pages=True)
    dom, console = chromium((sweep / "comparison.html").as_uri(), tmp_path, "--dump-dom")
    assert console == []
    chart = re.search(r'<svg class="chart" id="sweep-task-0".*?</svg>', dom)
    assert chart and chart.group(0).count('<g class="ci">') == 4  # score and success at each of 2 points
    assert "Wilson interval" in chart.group(0) and "t interval" in chart.group(0)
