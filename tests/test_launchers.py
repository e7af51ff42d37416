"""Multiruns through the joblib and Ray launchers gather their jobs into one comparison (slow)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


def multirun(tmp_path, *launcher: str) -> list[dict]:
    env = {**os.environ, "ROBOICL_DEMO_STORE": str(tmp_path / "demos"), "RAY_USAGE_STATS_ENABLED": "0"}
    sweep = tmp_path / "sweep"
    out = subprocess.run(
        [sys.executable, "-m", "roboicl_core", "-m", *launcher, "memory=anchored,first_recent",
         "layouts=1", "video=false", "step_limit=40", f"hydra.sweep.dir={sweep}"],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    rows = json.loads((sweep / "comparison.json").read_text())
    assert sorted(r["memory"] for r in rows) == ["anchored", "first_recent"]
    for r in rows:
        assert r["episodes"] == 1 and r["model_calls"] > 0
    return rows


@pytest.mark.slow
def test_joblib_launcher_runs_jobs_in_parallel_processes(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    multirun(tmp_path, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")


@pytest.mark.slow
def test_ray_launcher_on_a_local_instance(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    pytest.importorskip("ray")
    multirun(tmp_path, "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
             "+hydra.launcher.ray.init.include_dashboard=false")
