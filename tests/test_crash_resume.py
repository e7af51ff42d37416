"""Crash safety: an evaluation killed at any moment resumes to every episode exactly once, intact files.

The slow test runs the real command line (``python -m roboicl_core embodiment=toy_arm``, the toy arm
registered as a third-party plugin through an entry point, see ``tests/support/toy_plugin.py``), kills it with
SIGKILL at a seeded random moment, reruns the same command and checks the run directory. The fast
tests reproduce in-process what a kill can leave behind (a torn ``results.jsonl`` line, a half
written episode directory, stale temporary files) and check that resuming repairs it.
"""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.artifacts import read_jsonl
from roboicl_core.evaluate import episode_key, run_suite
from roboicl_core.settings import resolve
from tests.support import toy_plugin

#: Layouts whose targets the toy arm's scripted expert reaches in a few calls (layout 4 sits near
#: a singular pose and runs the full step limit, which would make the suite slow, not different).
LAYOUTS = (0, 1, 2, 3)
KEYS = {episode_key("reach", layout, 0, 0) for layout in LAYOUTS}


def check_run_dir(run_dir: Path, keys: set[str] = KEYS) -> list[dict]:
    """Every episode exactly once, and every result file complete and parseable."""
    lines = (run_dir / "results.jsonl").read_text(encoding="utf-8").splitlines()
    rows = [json.loads(line) for line in lines]  # no torn or glued line survives a resume
    got = [r["key"] for r in rows]
    assert sorted(got) == sorted(keys), f"episodes recorded {sorted(got)}, expected each of {sorted(keys)} once"
    results = json.loads((run_dir / "results.json").read_text())
    assert sorted(r["key"] for r in results["episodes"]) == sorted(keys)
    assert results["summary"]["episodes"] == len(keys)
    with open(run_dir / "results.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == len(keys)
    assert (run_dir / "summary.md").read_text().startswith("# RoboICL run")
    json.loads((run_dir / "provenance.json").read_text())
    for key in keys:
        ep = run_dir / "episodes" / key
        calls = {int(json.loads(line)["call"]) for line in (ep / "receipts.jsonl").read_text().splitlines()}
        requests = sorted(ep.glob("requests/*.json"))
        replies = sorted(ep.glob("replies/*.json"))
        assert len(requests) == len(replies) == len(calls) == next(r for r in rows if r["key"] == key)["model_calls"]
        for f in (*requests, *replies):
            json.loads(f.read_text())
        assert [json.loads(line)["step"] for line in (ep / "progress.jsonl").read_text().splitlines()][0] == 0
    return rows


# --------------------------------------------------------------------------------------------------
# In-process: what a kill leaves behind, repaired by a resume
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def toy_settings(third_party, tmp_path):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)

    def make(layouts=LAYOUTS[:2], **overrides):
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=[
                "embodiment=toy_arm", f"layouts=[{','.join(map(str, layouts))}]", "video=false",
                f"run_dir={tmp_path / 'run'}", f"demo_store={tmp_path / 'demos'}",
                *[f"{k}={v}" for k, v in overrides.items()],
            ])
        return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())

    return make


def test_toy_plugin_is_found_through_its_entry_point(toy_settings):
    settings = toy_settings()
    assert settings.embodiment == "toy_arm" and [t.name for t in settings.tasks] == ["reach"]
    info = {p.name: p for p in plugins.manager().info()}["toy_arm"]
    assert not info.builtin and info.distribution == toy_plugin.DIST
    assert info.registers == {"embodiment": ["toy_arm"], "task": ["toy_arm/reach"]}


def test_resume_after_a_torn_results_line_and_a_half_written_episode(toy_settings):
    from roboicl_core.report import write_reports

    settings = toy_settings()
    run_dir = Path(settings.run_dir)
    keys = {episode_key("reach", layout, 0, 0) for layout in LAYOUTS[:2]}
    first = run_suite(settings, progress=False)
    assert {r["key"] for r in first} == keys

    # A kill during the second episode's append: its line is torn, its directory half written,
    # and atomic writes in flight left their temporary files.
    jsonl = run_dir / "results.jsonl"
    text = jsonl.read_text()
    cut = text.rstrip("\n").rfind("\n") + 1
    jsonl.write_text(text[: cut + 40])
    torn_key = json.loads(text[cut:])["key"]
    half = run_dir / "episodes" / torn_key
    (half / "requests" / "0099.json").write_text('{"instructions": "cut he')
    (run_dir / ".results.json.abc123.tmp").write_text('{"summ')
    assert [r["key"] for r in read_jsonl(jsonl)] == [k for k in sorted(keys) if k != torn_key]

    rows = run_suite(settings, progress=False)
    assert sorted(r["key"] for r in rows) == sorted(keys)
    write_reports(run_dir, plots=False)
    check_run_dir(run_dir, keys)
    assert not (half / "requests" / "0099.json").exists()  # the interrupted attempt was replaced

    # A third run finds everything done and runs nothing.
    again = run_suite(settings, progress=False)
    assert len(again) == len(keys) and jsonl.read_text().count("\n") == len(keys)


def test_a_line_that_lost_only_its_newline_is_kept(toy_settings):
    settings = toy_settings(layouts=LAYOUTS[:2])
    run_dir = Path(settings.run_dir)
    run_suite(settings, progress=False)
    jsonl = run_dir / "results.jsonl"
    jsonl.write_text(jsonl.read_text().rstrip("\n"))  # complete record, newline never written
    more = toy_settings(layouts=LAYOUTS[:3])  # same fingerprint, one more layout
    rows = run_suite(more, progress=False)
    lines = jsonl.read_text().splitlines()
    assert len(rows) == len(lines) == 3 and len({json.loads(line)["key"] for line in lines}) == 3


def test_a_directory_of_other_settings_is_refused_and_left_as_it_was(toy_settings):
    from roboicl_core.artifacts import RunDirectoryError

    a = toy_settings(layouts=LAYOUTS[:1])
    run_suite(a, progress=False)
    run_dir = Path(a.run_dir)
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    b = toy_settings(layouts=LAYOUTS[:1], max_corrections=1)
    with pytest.raises(RunDirectoryError, match="other settings.*hydra.run.dir"):
        run_suite(b, progress=False)
    after = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before  # A's episodes, results and reports are untouched
    rows = run_suite(a, progress=False)  # A resumes: nothing left to run
    assert len(rows) == 1 and rows[0]["fingerprint"] == read_jsonl(run_dir / "results.jsonl")[0]["fingerprint"]


def test_a_second_process_on_a_run_directory_is_refused_with_the_holders_pid(toy_settings):
    import multiprocessing as mp

    from roboicl_core.artifacts import RunDirectoryError, run_directory_lock

    settings = toy_settings(layouts=LAYOUTS[:1])
    run_dir = Path(settings.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ctx = mp.get_context("fork")
    holding, release = ctx.Event(), ctx.Event()

    def hold():
        with run_directory_lock(run_dir):
            holding.set()
            release.wait(30)

    proc = ctx.Process(target=hold)
    proc.start()
    try:
        assert holding.wait(30)
        with pytest.raises(RunDirectoryError, match=rf"in use by process {proc.pid}"):
            run_suite(settings, progress=False)
        assert not (run_dir / "results.jsonl").exists()
    finally:
        release.set()
        proc.join(30)
    assert len(run_suite(settings, progress=False)) == 1  # free again once the holder is gone


# --------------------------------------------------------------------------------------------------
# A real process killed at random moments
# --------------------------------------------------------------------------------------------------


def cli(run_dir: Path) -> list[str]:
    return [
        sys.executable, "-m", "roboicl_core", "embodiment=toy_arm",
        f"layouts=[{','.join(map(str, LAYOUTS))}]", "video=false",
        "model.latency_s=0.15",  # spreads the suite over a few seconds so kills land mid-episode
        f"hydra.run.dir={run_dir}",
    ]


@pytest.mark.slow
def test_killed_suite_resumes_with_every_episode_exactly_once(tmp_path):
    env = toy_plugin.toy_env(tmp_path)
    killed_mid_run = 0
    report = []
    for seed in (0, 1, 2):
        rng = random.Random(seed)
        run_dir = tmp_path / f"run-{seed}"
        proc = subprocess.Popen(cli(run_dir), env=env, cwd=toy_plugin.ROOT, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            deadline = time.monotonic() + 60
            while not (run_dir / "provenance.json").exists():  # the suite has started
                assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
                assert time.monotonic() < deadline, "the suite did not start within 60 s"
                time.sleep(0.02)
            time.sleep(rng.uniform(0.0, 2.0))
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
            proc.stderr.close()
        before = len(read_jsonl(run_dir / "results.jsonl"))
        killed_mid_run += 0 < before < len(KEYS) or (before == 0 and proc.returncode == -signal.SIGKILL)
        again = subprocess.run(cli(run_dir), env=env, cwd=toy_plugin.ROOT, capture_output=True,
                               text=True, timeout=180)
        assert again.returncode == 0, again.stderr[-3000:]
        rows = check_run_dir(run_dir)
        assert all(r["score"] == 100.0 for r in rows)
        report.append(f"seed {seed}: killed with {before}/{len(KEYS)} episodes recorded")
    print("; ".join(report))
    assert killed_mid_run >= 2, report


def test_auto_blocks_fit_a_short_demonstration_and_explicit_blocks_do_not(toy_settings, caplog):
    from roboicl_core.evaluate import build_train
    from roboicl_core.windows import WindowSelectionError

    auto = toy_settings(layouts=LAYOUTS[:1], shots=1, horizon=2)  # the toy demo is 8 frames: 3 windows
    task = auto.tasks[0]
    factory = lambda: plugins.registry().get("embodiment", auto.embodiment)(**auto.embodiment_options)  # noqa: E731
    emb = factory()
    spec = emb.spec
    emb.close()
    horizon = auto.episode_for(task).horizon
    with caplog.at_level("WARNING", logger="roboicl"):
        bundle = build_train(auto, task, spec, horizon, factory, progress=False)
    assert len(bundle.episodes[0].starts) == 3 < auto.blocks_per_demo == 12
    assert "blocks_per_demo=auto uses 3 instead of 12" in caplog.text
    explicit = toy_settings(layouts=LAYOUTS[:1], shots=1, horizon=2, blocks_per_demo=12)
    with pytest.raises(WindowSelectionError, match="fewer than J=12"):
        build_train(explicit, task, spec, horizon, factory, progress=False)
