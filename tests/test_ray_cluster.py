"""A real local Ray cluster (``ray start --head``): episodes with ``executor=ray`` and a multirun
through ``hydra/launcher=ray_cluster`` (slow).

The cluster is started in its own directory with an environment that lacks the driver's
``ROBOICL_DEMO_STORE``, as a cluster started from another shell would be; the driver runs from
another directory. Everything must still land in the driver's run and sweep directories.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
pytest.importorskip("hydra_plugins.hydra_ray_launcher")

SAME = ("key", "score", "success", "model_calls", "steps", "tokens_in", "rejected_calls", "ended_by")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    head = tmp_path_factory.mktemp("head")
    env = {k: v for k, v in os.environ.items() if k not in ("ROBOICL_DEMO_STORE", "ROBOICL_LAUNCH_DIR")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    ray = Path(sys.executable).with_name("ray")
    log = open(head / "ray.log", "w")
    proc = subprocess.Popen([str(ray), "start", "--head", "--num-cpus=2", "--port=0", "--include-dashboard=false",
                             f"--temp-dir={head / 'tmp'}", "--block"], cwd=head, env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        address = None
        for _ in range(120):
            found = re.search(r"ray start --address='([^']+)'", (head / "ray.log").read_text())
            if found:
                address = found.group(1)
                break
            assert proc.poll() is None, (head / "ray.log").read_text()[-2000:]
            time.sleep(0.5)
        assert address, (head / "ray.log").read_text()[-2000:]
        yield address, head
    finally:
        # Stop this cluster (and only it): its processes are the session `ray start` leads.
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
        log.close()


def _cli(args: list[str], cwd: Path, demos: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "ROBOICL_DEMO_STORE": str(demos), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("ROBOICL_LAUNCH_DIR", None)
    out = subprocess.run([sys.executable, "-m", "roboicl_core", *args], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def _rows(run_dir: Path) -> list[tuple]:
    rows = [json.loads(line) for line in (run_dir / "results.jsonl").read_text().splitlines()]
    return sorted(tuple(r[k] for k in SAME) for r in rows)


def _files(run_dir: Path) -> dict[str, str]:
    paths = [*run_dir.glob("episodes/*/requests/*.json"), *run_dir.glob("episodes/*/receipts.jsonl"),
             *run_dir.glob("episodes/*/spec.json")]
    return {str(p.relative_to(run_dir)): p.read_text() for p in paths}


@pytest.mark.slow
def test_episodes_on_a_real_cluster_match_a_local_run(cluster, tmp_path):
    address, head = cluster
    suite = ["embodiment=bimanual", "task=pick_by_language", "layouts=4", "video=false"]
    _cli([*suite, f"hydra.run.dir={tmp_path / 'local'}"], tmp_path, tmp_path / "demos")
    # A run-wide request limit is kept by one actor the workers ask before each call.
    _cli([*suite, "executor=ray", f"executor.address={address}", "concurrency=2", "+model.max_requests_per_minute=600",
          f"hydra.run.dir={tmp_path / 'cluster'}"], tmp_path, tmp_path / "demos")
    assert _rows(tmp_path / "cluster") == _rows(tmp_path / "local") and len(_rows(tmp_path / "local")) == 4
    a, b = _files(tmp_path / "local"), _files(tmp_path / "cluster")
    assert a.keys() == b.keys() and len(a) > 40
    assert [k for k in a if a[k] != b[k]] == []
    assert {p.name for p in (tmp_path / "local" / "blobs").iterdir()} == \
        {p.name for p in (tmp_path / "cluster" / "blobs").iterdir()}
    # Nothing was written where the cluster was started.
    assert sorted(p.name for p in head.iterdir()) == ["ray.log", "tmp"]


@pytest.mark.slow
def test_a_multirun_on_a_real_cluster_gathers_its_jobs_where_it_was_launched(cluster, tmp_path):
    address, head = cluster
    driver = tmp_path / "driver"
    driver.mkdir()
    _cli(["-m", "hydra/launcher=ray_cluster", f"hydra.launcher.ray.init.address={address}",
          "memory=anchored,first_recent", "shots=1", "layouts=1", "video=false", "step_limit=40"],
         driver, tmp_path / "demos")
    comparison = list(driver.glob("multirun/*/comparison.json"))
    assert len(comparison) == 1
    rows = json.loads(comparison[0].read_text())
    assert sorted(r["memory"] for r in rows) == ["anchored", "first_recent"]
    assert all(r["episodes"] == 1 and r["model_calls"] > 0 for r in rows)
    assert any((tmp_path / "demos").rglob("*.hdf5"))  # the store the driver's shell named
    assert sorted(p.name for p in head.iterdir()) == ["ray.log", "tmp"]
