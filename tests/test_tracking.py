"""``tracking.mlflow=true``: a real run logs its episodes, summary and reports to a local MLflow store."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "roboicl_core", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=600)


def test_a_run_logs_its_episodes_and_summary_to_mlflow_and_a_rerun_keeps_one_run(tmp_path):
    pytest.importorskip("mlflow", reason="the optional 'tracking' extra (mlflow-skinny) is not installed")
    os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    from mlflow.tracking import MlflowClient

    store = tmp_path / "mlruns"
    args = ("task=lift", "layouts=2", "step_limit=15", "video=false", "tracking.mlflow=true",
            f"tracking.uri={store}", "tracking.experiment=roboicl-test", f"hydra.run.dir={tmp_path / 'run'}")
    out = _cli(*args)
    assert out.returncode == 0, out.stderr[-2000:]
    client = MlflowClient(tracking_uri=store.as_uri())
    experiment = client.get_experiment_by_name("roboicl-test")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    episodes = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == 1 and len(episodes) == 2
    parent = parents[0]
    assert (tmp_path / "run" / "mlflow_run_id").read_text() == parent.info.run_id
    assert "overall" in parent.data.metrics and parent.data.params["embodiment"] == "franka"
    assert {e.data.params["task"] for e in episodes} == {"lift"} and all("score" in e.data.metrics for e in episodes)
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"summary.md", "results.csv", "config.yaml"} <= artifacts

    again = _cli(*args)  # resumes: nothing to run, the same MLflow run gets the summary again
    assert again.returncode == 0, again.stderr[-2000:]
    assert len(client.search_runs([experiment.experiment_id])) == 3


def test_tracking_without_mlflow_installed_names_the_extra(tmp_path, monkeypatch):
    import importlib.util

    from test_config import composed

    from roboicl_core import plugins
    from roboicl_core.settings import ConfigError, resolve

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mlflow" else real(name, *a))
    with pytest.raises(ConfigError, match=r"roboicl\[tracking\]"):
        resolve(composed("tracking.mlflow=true"), plugins.registry())
