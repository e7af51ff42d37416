"""Every report states the settings an episode ran with, not the ones the configuration asked for.

The toy arm's demonstration holds 3 windows of H=2, so ``blocks_per_demo=auto`` (12 at K=1) is lowered
to J=3 by the run; ``memory_slots=auto`` resolves to B=12 and ``horizon=auto`` to the task's H. The
fast tests run real suites on the toy arm (a third-party plugin, ``tests/support/toy_plugin.py``) and
read results.json, results.csv, summary.md, settings.json and a sweep comparison built from them.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.artifacts import read_jsonl
from roboicl_core.evaluate import fingerprint, run_suite
from roboicl_core.report import write_reports
from roboicl_core.settings import resolve
from roboicl_core.sweep import gather, write_comparison
from tests.support import toy_plugin

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def toy_run(third_party, tmp_path):
    """``toy_run(name, **overrides)``: settings of a toy-arm run in ``tmp_path/name`` (one layout)."""
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)

    def make(name="run", **overrides):
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=[
                "embodiment=toy_arm", "layouts=[0]", "video=false",
                f"run_dir={tmp_path / name}", f"demo_store={tmp_path / 'demos'}",
                *[f"{k}={v}" for k, v in overrides.items()],
            ])
        return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())

    return make


def _horizon(settings):
    return settings.episode_for(settings.tasks[0]).horizon


def test_a_run_that_lowers_j_states_the_resolved_j_b_and_h_in_every_report(toy_run):
    settings = toy_run(shots=1, horizon=2)  # J auto (12 asked), B auto, H 2
    assert (settings.blocks_per_demo, settings.episode.slots) == (12, 12)
    rows = run_suite(settings, progress=False)
    run_dir = Path(settings.run_dir)
    row = rows[0]
    request = json.loads(next((run_dir / "episodes").glob("*/requests/0000.json")).read_text())
    train_calls = [m for m in request["messages"]
                   if m.get("type") == "tool_call" and str(m.get("call_id")).startswith("train_")]
    assert len(train_calls) == 3  # what the requests held: K=1 x J=3 TRAIN act calls
    assert row["blocks_per_demo"] == 3 and row["blocks_per_demo_requested"] == "auto"
    assert row["memory_slots"] == 12 and row["memory_slots_requested"] == "auto"
    assert row["horizon"] == 2 and "horizon_requested" not in row  # asked for 2, ran 2
    assert row["plan_rows"] == 2 and row["window_method"] == "uniform" and len(row["demonstrations"]) == 1

    write_reports(run_dir, plots=False)
    record = json.loads((run_dir / "settings.json").read_text())
    assert record["fingerprint"] == fingerprint(settings)
    assert record["requested"]["blocks_per_demo"] == "auto" and record["tasks"]["reach"]["blocks_per_demo"] == 3
    results = json.loads((run_dir / "results.json").read_text())
    assert results["episodes"][0]["blocks_per_demo"] == 3
    assert results["settings"]["tasks"]["reach"]["blocks_per_demo"] == 3
    with open(run_dir / "results.csv", newline="") as fh:
        (csv_row,) = list(csv.DictReader(fh))
    assert (csv_row["blocks_per_demo"], csv_row["memory_slots"], csv_row["horizon"]) == ("3", "12", "2")
    assert csv_row["blocks_per_demo_requested"] == "auto" and csv_row["demonstrations"] == row["demonstrations"][0]
    md = (run_dir / "summary.md").read_text()
    assert f"| reach | 1 | 3 | 12 | 2 | 2 | uniform | {row['demonstrations'][0]} |" in md
    assert "reach: blocks_per_demo=auto, memory_slots=auto" in md


def test_a_sweep_comparison_shows_each_jobs_resolved_j_b_and_h(toy_run, tmp_path):
    sweep = tmp_path / "sweep"
    jobs = (("shots=0", 0, {"shots": 0}), ("shots=1", 1, {"shots": 1, "horizon": 2}))
    for name, num, overrides in jobs:
        settings = toy_run(f"sweep/job{num}", **overrides)
        run_suite(settings, progress=False)
        hydra = Path(settings.run_dir) / ".hydra"
        hydra.mkdir()
        (hydra / "hydra.yaml").write_text(f"hydra:\n  job:\n    num: {num}\n")
        (hydra / "overrides.yaml").write_text(f"- {name}\n")
    zero_h = _horizon(toy_run("x", shots=0))
    rows = gather(sweep)
    assert [(r["shots"], r["blocks_per_demo"], r["memory_slots"], r["horizon"]) for r in rows] == [
        (0, 0, 25, zero_h), (1, 3, 12, 2)]
    assert rows[1]["window_method"] == "uniform" and rows[0]["window_method"] is None
    write_comparison(sweep)
    md = (sweep / "comparison.md").read_text()
    assert "| job (knobs that differ) | K | J | B | H | P | windows |" in md
    assert f"| shots=0 | 0 | 0 | 25 | {zero_h} | {zero_h} | - |" in md
    assert "| shots=1 | 1 | 3 | 12 | 2 | 2 | uniform |" in md
    assert json.loads((sweep / "comparison.json").read_text())[1]["blocks_per_demo"] == 3


def test_a_sweep_job_whose_tasks_resolved_j_differently_lists_each_task(tmp_path):
    from roboicl_core.artifacts import append_jsonl
    from tests.test_report import row

    job = tmp_path / "shots=1"
    append_jsonl(job / "results.jsonl", row("lift", "Open", 0, 100, shots=1, blocks_per_demo=8))
    append_jsonl(job / "results.jsonl", row("door", "Open", 0, 50, shots=1, blocks_per_demo=11))
    (r,) = gather(tmp_path)
    assert r["blocks_per_demo"] == {"door": 11, "lift": 8} and r["memory_slots"] == 25
    write_comparison(tmp_path)
    assert "| shots=1 | 1 | door 11, lift 8 | 25 |" in (tmp_path / "comparison.md").read_text()


def test_rows_from_before_the_settings_record_still_report_and_resume(toy_run):
    """A row without the new keys (an older run) is read as it is; the fingerprint is unchanged, so a
    rerun skips the episode it holds and the report shows what that row states."""
    settings = toy_run(shots=1, horizon=2)
    first = run_suite(settings, progress=False)
    run_dir = Path(settings.run_dir)
    old = {k: v for k, v in first[0].items()
           if k not in ("plan_rows", "window_method", "demonstrations") and not k.endswith("_requested")}
    (run_dir / "results.jsonl").write_text(json.dumps(old) + "\n")
    (run_dir / "settings.json").unlink()
    again = run_suite(settings, progress=False)  # nothing to run: the recorded key is skipped
    assert [r["key"] for r in again] == [old["key"]] and len(read_jsonl(run_dir / "results.jsonl")) == 1
    write_reports(run_dir, plots=False)
    md = (run_dir / "summary.md").read_text()
    assert "| reach | 1 | 3 | 12 | 2 | - | - | - |" in md


@pytest.mark.slow
def test_franka_tasks_all_with_one_demonstration_completes(tmp_path):
    """``tasks=all shots=1`` on the Franka: door's demonstrations need the terminal-fallback windows."""
    env = {**os.environ, "MUJOCO_GL": "egl", "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "roboicl_core", "embodiment=franka", "tasks=all", "shots=1", "layouts=1",
         "video=false", f"demo_store={tmp_path / 'demos'}", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = read_jsonl(tmp_path / "run" / "results.jsonl")
    by_task = {r["task"]: r for r in rows}
    assert set(by_task) == {"lift", "stack", "pick_place_can", "nut_assembly_square", "door"}
    assert by_task["door"]["window_method"] == "terminal_fallback"
    assert by_task["door"]["window_method_requested"] == "uniform"
    print(f"tasks=all shots=1 layouts=1: {time.perf_counter() - t0:.0f} s")


def test_a_terminal_window_out_of_bounds_names_a_setting_that_exists(toy_run):
    """The uniform rule's refusal names ``window_method=terminal_fallback``, and that setting resolves."""
    from roboicl_core.windows import WindowSelectionError, select_windows

    with pytest.raises(WindowSelectionError) as err:
        select_windows(20, 2, 3, [True] * 17 + [False])
    knob = "window_method=terminal_fallback"
    assert knob in str(err.value)
    assert toy_run(shots=1, window_method="terminal_fallback").window_method == "terminal_fallback"


def test_door_selects_its_windows_by_the_terminal_fallback_rule_by_default():
    from roboicl_franka.tasks import TASKS

    assert [name for name, t in TASKS.items() if t.spec.terminal_fallback] == ["door"]
