"""The episode viewer over a real run directory (toy MuJoCo arm, TRAIN context, rejected replies),
checked as files, over HTTP, and rendered in headless Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import pytest

from roboicl_core import viewer
from roboicl_core.artifacts import EpisodeArtifacts, append_jsonl
from roboicl_core.demo_store import record_demonstration
from roboicl_core.demos import build_train_bundle
from roboicl_core.episode import EpisodeSettings, run_episode
from roboicl_core.evaluate import episode_key, result_row
from roboicl_core.memory import SELECTORS
from roboicl_core.report import write_reports
from roboicl_core.request_files import read_request
from roboicl_core.settings import RunSettings
from roboicl_core.types import ActCall, ModelReply, Usage
from roboicl_models.scripted import ScriptedModel
from tests.support import icl_helpers as h
from tests.support.toy_arm import REACH_TASK, TOY_ARM_SPEC, ToyArm

LAYOUT = 3
KEY = episode_key(REACH_TASK.name, LAYOUT, 1, 0)
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class FlakyScripted:
    """The scripted expert, except that its 2nd reply breaks the per-step bound and its 3rd holds
    no tool call: the episode must turn both into zero-step receipts the viewer shows."""

    name = label = "flaky-scripted"
    privileged = True

    def __init__(self) -> None:
        self.inner = ScriptedModel()
        self.calls = 0

    def start_episode(self, info) -> None:
        self.inner.start_episode(info)

    def propose(self, request) -> ModelReply:
        self.calls += 1
        if self.calls == 2:
            args = json.dumps({"actions": [[0.5] * 7] * 2, "execution_note": "one big jump"})
            return ModelReply(call=ActCall("call_big", args), usage=Usage(calls=1, input_tokens=100))
        if self.calls == 3:
            return ModelReply(call=None, usage=Usage(calls=1), error="the reply held no act tool call")
        return self.inner.propose(request)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A real one-episode run directory: TRAIN from a recorded toy-arm demonstration, horizon 2."""
    root = tmp_path_factory.mktemp("viewer-run")
    arm = ToyArm()
    try:
        demo = record_demonstration(arm, REACH_TASK, layout=REACH_TASK.demo_layout(0), seed=0)
        train = build_train_bundle([demo], arm.spec, 2, 2)
        recorder = EpisodeArtifacts(root, KEY, arm.spec)
        try:
            result = run_episode(arm, REACH_TASK, LAYOUT, 0, FlakyScripted(), SELECTORS["anchored"](),
                                 EpisodeSettings(horizon=2, slots=3), train=train, recorder=recorder)
        finally:
            recorder.close()
    finally:
        arm.close()
    settings = RunSettings(
        command="run", embodiment="toy_arm", embodiment_options={}, tasks=(REACH_TASK,), model="scripted",
        model_options={}, memory="anchored", memory_options={},
        gate="none", gate_options={}, shots=1, blocks_per_demo=2,
        episode=EpisodeSettings(horizon=2, slots=3, image_cap=50, max_corrections=2, step_limit=None),
        layouts=(LAYOUT,), seed=0, episodes=1, demo_store=str(root / "demos"), run_dir=str(root), video=True)
    append_jsonl(root / "results.jsonl", result_row(result, settings, KEY, "test", privileged=True,
                                                    model=FlakyScripted.label))
    write_reports(root)
    assert result.success and result.rejected_calls == 2  # the fixture is what the tests think it is
    return root


class Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.refs: list[tuple[str, str, dict]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for name in ("src", "href", "poster"):
            if a.get(name):
                self.refs.append((tag, a[name], a))


def local_refs(page: Path) -> list[tuple[str, str, dict]]:
    parser = Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return [(t, r, a) for t, r, a in parser.refs if not r.startswith(("#", "data:"))]


def test_report_is_static_and_every_reference_resolves_from_disk(run_dir):
    index = viewer.write_report(run_dir)
    page = run_dir / "episodes" / KEY / viewer.PAGE
    assert index == run_dir / viewer.PAGE and page.exists()
    for html_file in (index, page):
        refs = local_refs(html_file)
        assert refs
        for tag, ref, attrs in refs:
            assert "://" not in ref and not ref.startswith("/"), ref  # relative: opens from disk
            assert (html_file.parent / ref).resolve().exists(), f"{html_file.name}: {ref} does not exist"
            if tag == "img" and "blobs/" in ref:
                assert attrs.get("loading") == "lazy"
    text = index.read_text()
    assert 'id="episodes"' in text and f"episodes/{KEY}/{viewer.PAGE}" in text
    assert "scores.png" in text and "calls.png" in text

    ep = page.read_text()
    calls = len(list((run_dir / "episodes" / KEY / "requests").glob("*.json")))
    assert ep.count('<section class="call"') == calls == 6
    assert "invalid_action_tensor" in ep and "no_valid_act_call" in ep  # the two rejections
    assert "gap [2,5)" in ep  # TRAIN's unshown interval between the two blocks
    assert "one big jump" in ep and "scripted expert" in ep  # execution notes
    assert ep.count('class="panel"') == 3 * 5  # translation, rotation, gripper per call with an act matrix
    assert 'src="video.mp4"' in ep and "reached" in ep


def test_requests_split_into_train_and_live_as_sent(run_dir):
    ep_dir = run_dir / "episodes" / KEY
    view = viewer.load_episode(run_dir, KEY)
    assert [c.index for c in view.calls] == list(range(6)) and view.arms == ["arm"]
    spec = TOY_ARM_SPEC.with_bounds(REACH_TASK.max_translation_m, REACH_TASK.max_rotation_rad)
    assert view.bounds == (spec.max_translation_m, spec.max_rotation_rad)
    for call in view.calls:
        raw = read_request(ep_dir, call.index)
        ctx = call.request
        shas = [p["sha256"] for m in raw["messages"] for p in m.get("parts", ()) if p["type"] == "image"]
        shown = [i.sha256 for i in ctx.train + ctx.live if i.kind == "obs"]
        assert shown == shas and len(shas) == raw["image_count"]
        assert ctx.train_signature == view.calls[0].request.train_signature  # TRAIN is fixed
        current = [i for i in ctx.live if i.current]
        assert len(current) == 1 and current[0].step == raw["step"]
    second, third = view.calls[1], view.calls[2]
    assert second.kind == "invalid" and third.kind == "no_call"
    # The third request shows the second's rejection after the current observation.
    tail = viewer._split_current(view.calls[2].request.live)[2]
    assert [i.label for i in tail] == ["invalid_action_tensor"]
    assert view.calls[-1].score_after["score"] == 100


def test_unchanged_pages_are_not_rebuilt(run_dir):
    page = viewer.write_episode_page(run_dir, KEY, row=None, force=True)  # as while the episode runs
    later = page.stat().st_mtime_ns + 10**9

    def touch_later():  # newer than every input file
        os.utime(page, ns=(later, later))

    touch_later()
    viewer.write_report(run_dir)  # the result row arrived since: rebuilt although newer
    assert page.stat().st_mtime_ns != later and viewer.FINISHED_MARK in page.read_text()
    touch_later()
    viewer.write_report(run_dir)
    assert page.stat().st_mtime_ns == later
    viewer.write_report(run_dir, force=True)
    assert page.stat().st_mtime_ns != later


def test_an_episode_still_running_is_listed_and_viewable(run_dir, tmp_path):
    live = tmp_path / "run"
    shutil.copytree(run_dir, live, ignore=shutil.ignore_patterns(viewer.PAGE, "results.*", "progress.jsonl"))
    index = viewer.write_report(live)
    assert "unfinished (no result row)" in index.read_text()
    page = (live / "episodes" / KEY / viewer.PAGE).read_text()
    assert "no row in results.jsonl yet" in page and viewer.FINISHED_MARK not in page
    assert page.count('<section class="call"') == 6


def test_a_request_file_is_labelled_a_delta_only_when_it_is_one(run_dir, tmp_path):
    mixed = tmp_path / "run"
    shutil.copytree(run_dir, mixed, ignore=shutil.ignore_patterns(viewer.PAGE))
    ep_dir = mixed / "episodes" / KEY
    whole = read_request(ep_dir, 1)  # as a run from before delta files stored every request
    (ep_dir / "requests" / "0001.json").write_text(json.dumps(whole))
    viewer.write_report(mixed)
    page = (ep_dir / viewer.PAGE).read_text()
    assert '<a href="requests/0000.json">request</a>' in page and '<a href="requests/0001.json">request</a>' in page
    assert '<a href="requests/0002.json">request (stored as a delta)</a>' in page
    assert viewer.load_episode(mixed, KEY).calls[2].request.step == viewer.load_episode(run_dir, KEY).calls[2].request.step


def test_a_reply_error_with_a_lone_surrogate_does_not_stop_the_report(run_dir, tmp_path):
    odd = tmp_path / "run"
    shutil.copytree(run_dir, odd, ignore=shutil.ignore_patterns(viewer.PAGE))
    reply = odd / "episodes" / KEY / "replies" / "0002.json"
    data = json.loads(reply.read_text())
    data["error"] = "provider said \ud800 and stopped"  # a lone surrogate, as json.loads gives it
    reply.write_text(json.dumps(data))
    viewer.write_report(odd)
    assert "provider said ? and stopped" in (odd / "episodes" / KEY / viewer.PAGE).read_text()


def test_cli_view_writes_the_report_and_refuses_a_non_run_dir(run_dir, tmp_path, capsys):
    from roboicl_core.__main__ import main

    assert main(["view", str(run_dir)]) == 0
    assert str(run_dir / viewer.PAGE) in capsys.readouterr().out
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds neither results.jsonl nor episodes/" in err and "pass a run directory" in err


def test_serving_on_localhost_with_byte_ranges(run_dir):
    server, thread = viewer.serve_in_thread(run_dir, port=0)
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1"
        base = f"http://{host}:{port}"
        with urllib.request.urlopen(f"{base}/") as resp:  # redirected to the index
            assert resp.status == 200 and 'id="episodes"' in resp.read().decode()
        with urllib.request.urlopen(f"{base}/episodes/{KEY}/{viewer.PAGE}") as resp:
            assert '<section class="call"' in resp.read().decode()
        video = (run_dir / "episodes" / KEY / "video.mp4").read_bytes()
        req = urllib.request.Request(f"{base}/episodes/{KEY}/video.mp4", headers={"Range": "bytes=10-99"})
        with urllib.request.urlopen(req) as resp:
            assert resp.status == 206 and resp.read() == video[10:100]
            assert resp.headers["Content-Range"] == f"bytes 10-99/{len(video)}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


# ---- rendered in a real browser ------------------------------------------------------------------


def chromium_binary() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def chromium(url: str, tmp_path: Path, *mode: str) -> tuple[str, list[str]]:
    """Run headless Chromium on ``url`` in a fresh profile; returns (stdout, console lines)."""
    profile = tmp_path / f"profile-{len(list(tmp_path.glob('profile-*')))}"
    proc = subprocess.run(
        [chromium_binary(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--enable-logging=stderr",
         "--v=0", "--hide-scrollbars", "--window-size=1400,2400", "--run-all-compositor-stages-before-draw",
         "--virtual-time-budget=10000", *mode, url],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    # The pages never log: any console line is an error, an uncaught exception or a failed load.
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line or "Uncaught" in line]
    return proc.stdout, console


def call_image_classes(dom: str) -> list[list[str]]:
    """Per call card, the class attribute of each of its images ("loaded" once the browser drew it)."""
    cards = re.findall(r'<section class="call".*?</section>', dom, flags=re.S)
    return [[m.group(1) if (m := re.search(r'class="([^"]*)"', tag)) else "" for tag in re.findall(r"<img[^>]*>", c)]
            for c in cards]


@pytest.mark.slow
def test_pages_render_in_headless_chromium(run_dir, tmp_path):
    if chromium_binary() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium); .ci/run installs it")
    index = viewer.write_report(run_dir)
    page = run_dir / "episodes" / KEY / viewer.PAGE

    dom, console = chromium(index.as_uri(), tmp_path, "--dump-dom")
    assert console == []
    table = re.search(r'<table id="episodes">.*?</table>', dom, flags=re.S)
    assert table and KEY in table.group(0) and "reach" in table.group(0)
    assert re.search(r'<img[^>]*src="scores.png"[^>]*class="[^"]*loaded', dom)

    dom, console = chromium(page.as_uri(), tmp_path, "--dump-dom")
    assert console == []
    cards = call_image_classes(dom)
    assert len(cards) == 6
    # The instruction text the model read, and what each request changed against the previous one.
    assert re.search(r'<details class="instructions"><summary>Instructions the model read.*?</summary><pre>', dom,
                     flags=re.S)
    diffs = re.findall(r"request vs call (\d+): first (\d+) messages shared, (\d+) new", dom)
    assert [int(d[0]) for d in diffs] == list(range(5)) and all(int(d[2]) > 0 for d in diffs)
    first = cards[0]  # TRAIN is shown once above; the first call carries its current observation
    assert first and all("loaded" in c for c in first), first
    assert not any("missing" in c for card in cards for c in card)

    server, thread = viewer.serve_in_thread(run_dir, port=0)
    try:
        host, port = server.server_address[:2]
        dom, console = chromium(f"http://{host}:{port}/episodes/{KEY}/{viewer.PAGE}", tmp_path, "--dump-dom")
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)
    assert console == [] and all("loaded" in c for c in call_image_classes(dom)[0])

    shot = tmp_path / "episode.png"
    chromium(page.as_uri(), tmp_path, f"--screenshot={shot}")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000


def test_two_arm_layout_is_read_from_the_episode_spec_not_the_instructions():
    from roboicl_core.artifacts import spec_document

    spec = spec_document(h.bimanual_spec().with_bounds(0.02, 0.1), horizon=10, plan_rows=10, step_limit=500)
    spec = json.loads(json.dumps(spec))  # as read back from spec.json
    assert viewer.arm_names(spec, 14) == ["left", "right"]
    assert viewer.arm_names(None, 14) == ["arm0", "arm1"] and viewer.arm_names(None, 7) == ["arm"]
    assert viewer.state_prefixes(spec, ["left", "right"]) == {"left": "left_", "right": "right_"}
    assert viewer.step_bounds(spec) == (0.02, 0.1) and viewer.step_bounds(None) is None
    tiles = viewer.camera_tiles(spec)
    assert [t[0] for t in tiles] == [c.name for c in h.bimanual_spec().cameras] and tiles[0][1] == 0
    rows = [[0.01, 0, 0, 0, 0, 0.05, 1.0, 0, -0.01, 0, 0, 0, 0, 0.0]] * 3
    svg = viewer.act_plot(rows, ["left", "right"], (0, 1), (0.02, 0.1))
    assert svg.count('class="panel"') == 6 and ">left<" in svg and ">right<" in svg


def test_rerun_recording_of_an_episode(run_dir, tmp_path):
    rr = pytest.importorskip("rerun", reason="the optional 'rerun' extra (rerun-sdk) is not installed")
    out = viewer.export_rerun(run_dir, KEY, tmp_path / "episode.rrd")
    recording = rr.dataframe.load_recording(str(out))
    paths = {c.entity_path for c in recording.schema().component_columns()}
    for entity in ("/cameras/image", "/world/arm/measured", "/world/arm/commanded", "/gripper/arm/target",
                   "/pose/arm/x/commanded", "/pose/arm/x/measured", "/score", "/score/stages",
                   "/transcript/reply", "/transcript/receipt"):
        assert entity in paths, entity
    assert "step" in [c.name for c in recording.schema().index_columns()]
    # The rebuilt commands end where the executor says its last command was.
    view = viewer.load_episode(run_dir, KEY)
    by_step = {step: pose for step, pose, _ in viewer.commanded_poses(view)["arm"]}
    for call in view.calls:
        for kind, r in call.receipts:
            if kind == "execution" and r["executed_steps"]:
                end = r["executed_step_interval"][1]
                assert by_step[end] == pytest.approx(r["last_submitted_command"]["ee_pose"], abs=1e-5)
    with pytest.raises(ValueError, match="is not an episode"):
        viewer.export_rerun(run_dir, "nope")


@pytest.mark.slow
def test_a_sweep_page_renders_in_headless_chromium_and_links_each_job(run_dir, tmp_path):
    if chromium_binary() is None:
        pytest.skip("Chromium is not installed (apt-get install chromium); .ci/run installs it")
    from roboicl_core.sweep import write_comparison

    sweep = tmp_path / "sweep"
    for name in ("memory=anchored", "memory=first_recent"):
        shutil.copytree(run_dir, sweep / name)
    rows = write_comparison(sweep, pages=True)
    assert len(rows) == 2
    dom, console = chromium((sweep / "comparison.html").as_uri(), tmp_path, "--dump-dom")
    assert console == []
    links = re.findall(r'<a href="([^"]+)">', dom)
    assert len(links) == 2 and all((sweep / link).exists() for link in links)


def test_a_request_diff_names_what_is_shared_new_and_dropped():
    from roboicl_core.request_diff import diff

    def user(text):
        return {"role": "user", "parts": [{"type": "text", "text": text}]}

    old = {"instructions": "I", "tool": {}, "messages": [user("task"), user("obs 0"), user("obs 5")]}
    new = {"instructions": "I", "tool": {}, "messages": [user("task"), user("gap 0-5"), user("obs 5"), user("obs 10")]}
    d = diff(old, new)
    assert d.shared_prefix == 1 and not d.instructions_changed
    assert d.added == ["user: gap 0-5", "user: obs 10"] and d.dropped == ["user: obs 0"]
    assert diff(new, new).added == [] and diff(new, new).shared_prefix == 4


def test_the_episode_video_shows_the_step_and_score_on_each_frame(tmp_path):
    import imageio.v3 as iio
    import numpy as np

    from roboicl_core.types import Observation, Progress

    spec = h.franka_spec(width=320, height=240)
    rec = EpisodeArtifacts(tmp_path, "ep", spec, video=True)
    black = {c.name: np.zeros((c.height, c.width, 3), np.uint8) for c in spec.cameras}
    rec.step(0, Progress(25.0, ("reach",), False))
    rec.decision_frame(Observation(0, h.robot_state(spec, 0), black))
    rec.close()
    frame = iio.imread(tmp_path / "episodes" / "ep" / "video.mp4", index=0)
    corner, rest = frame[:30, :150], frame[60:, 200:]
    assert corner.max() > 200 and rest.max() < 40  # white text on the left corner, the views untouched
