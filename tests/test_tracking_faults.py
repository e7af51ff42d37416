"""Tracking that survives a crash: real ``python -m roboicl_core`` runs stopped mid-episode, seen in MLflow and W&B.

Each run is the toy arm (``tests/support/toy_plugin.py``) through the command line, with both
trackers on: an MLflow SQLite store and an offline W&B run under ``tmp_path``. A model that raises
at its first call must leave the MLflow runs ``FAILED`` with the error and a W&B exit code of 1;
SIGTERM and SIGINT while the provider holds the second call must leave them ``KILLED`` with 143 /
130. A finished run has per-call metrics with steps, the run's params (tasks, layouts, seed, the
litellm model string, the resolved J/B/H), the episode's video, and no W&B name clashes; and
``mlflow server`` from the ``tracking`` extra serves it over its REST API.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from roboicl_core import hookimpl
from tests.support import fake_distribution, toy_plugin
from tests.support import fake_provider as fp
from tests.test_secrets import hold_still
from tests.test_tracking import _wandb_records

pytest.importorskip("mlflow", reason="the optional 'tracking' extra is not installed")
pytest.importorskip("sqlalchemy", reason="the 'tracking' extra (full mlflow: its SQLite store) is not installed")
pytest.importorskip("wandb", reason="the optional 'wandb' extra is not installed")
pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")

MODEL = "openai/fake-vlm"
ERROR = "the model broke at its first call"


class RaisingModel:
    """A model backend with a bug: its first ``propose`` raises (an error, not a refusal)."""

    name = label = "raising"

    def start_episode(self, info: object) -> None:
        pass

    def propose(self, request: object) -> object:
        raise RuntimeError(ERROR)


@hookimpl
def roboicl_register(registrar):  # this module is also a third-party plugin in the subprocesses below
    registrar.model("raising", lambda **options: RaisingModel())


@hookimpl
def roboicl_config_searchpath():  # its config group model/raising.yaml, written by _env
    conf = os.environ.get("ROBOICL_TEST_RAISING_CONF")
    return [f"file://{conf}"] if conf else None


def _env(tmp_path: Path) -> dict[str, str]:
    site = toy_plugin.toy_site(tmp_path)
    if not list(site.glob("roboicl_raising_model-*")):
        fake_distribution(site, "roboicl-raising-model", {"raising": "tests.test_tracking_faults"})
    conf = tmp_path / "raising_conf"
    (conf / "model").mkdir(parents=True, exist_ok=True)
    (conf / "model" / "raising.yaml").write_text("name: raising\n")
    home = tmp_path / "wandb-home"
    return toy_plugin.toy_env(tmp_path, ROBOICL_TEST_RAISING_CONF=str(conf), WANDB_SILENT="true",
                              XDG_CACHE_HOME=str(home / "cache"), WANDB_CACHE_DIR=str(home / "cache"),
                              WANDB_CONFIG_DIR=str(home / "config"), WANDB_DATA_DIR=str(home / "data"))


def _args(tmp_path: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "roboicl_core", "embodiment=toy_arm", "layouts=[0]", "step_limit=20", *extra,
            "tracking.mlflow=true", f"tracking.uri={tmp_path / 'mlflow.db'}", "tracking.experiment=faults",
            "tracking.wandb=true", f"tracking.wandb_dir={tmp_path / 'wandb'}", f"hydra.run.dir={tmp_path / 'run'}"]


def _litellm(url: str) -> list[str]:
    return ["model=litellm", f"model.name={MODEL}", f"model.api_base={url}/v1", "model.api_key=sk-test"]


def _mlflow_runs(tmp_path: Path) -> tuple[object, list, object]:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("faults")
    runs = client.search_runs([experiment.experiment_id])
    (parent,) = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    return parent, [r for r in runs if "mlflow.parentRunId" in r.data.tags], client


def _wandb(tmp_path: Path) -> list:
    run_id = (tmp_path / "run" / "wandb_run_id").read_text()
    (offline,) = (tmp_path / "wandb").glob(f"wandb/offline-run-*-{run_id}")
    return _wandb_records(offline / f"run-{run_id}.wandb")


def _wandb_exit(records: list) -> int:
    (code,) = [r.exit.exit_code for r in records if r.WhichOneof("record_type") == "exit"]
    return int(code)


def test_a_run_whose_model_raises_mid_episode_ends_failed_with_the_error_and_exit_1(tmp_path):
    out = subprocess.run(_args(tmp_path, "model=raising"), env=_env(tmp_path), cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and ERROR in out.stderr, out.stderr[-3000:]
    parent, episodes, _ = _mlflow_runs(tmp_path)
    assert parent.info.status == "FAILED" and ERROR in parent.data.tags["roboicl.error"]
    (episode,) = episodes
    assert episode.info.status == "FAILED" and "RuntimeError" in episode.data.tags["roboicl.error"]
    assert {"tasks": "reach", "layouts": "0", "seed": "0", "model": "raising"}.items() <= parent.data.params.items()
    assert _wandb_exit(_wandb(tmp_path)) == 1


@pytest.mark.parametrize("signum, status, code", [(signal.SIGTERM, "KILLED", 143), (signal.SIGINT, "KILLED", 130)],
                         ids=["SIGTERM", "SIGINT"])
def test_a_run_stopped_by_a_signal_mid_episode_ends_killed_with_the_signal_exit_code(tmp_path, signum, status, code):
    with fp.FakeProvider(lifetime_s=200, default=fp.tool_call(hold_still())) as srv:
        srv.script(fp.tool_call(hold_still()), fp.stall(120))  # the second call never returns
        # SIGINT at its default in the child: a shell without job control starts background jobs (a CI
        # script run with &) with SIGINT ignored, and Python then never raises KeyboardInterrupt.
        proc = subprocess.Popen(_args(tmp_path, *_litellm(srv.url)), env=_env(tmp_path), cwd=tmp_path,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            deadline = time.monotonic() + 240
            while len(srv.requests) < 2 and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
            assert len(srv.requests) == 2, proc.communicate(timeout=30)[1][-3000:]
            proc.send_signal(signum)
            try:  # the run closes its MLflow and W&B runs first: on a loaded machine that can take a while
                _, err = proc.communicate(timeout=300)
            except subprocess.TimeoutExpired:
                proc.kill()
                raise AssertionError(f"still running 300 s after {signal.Signals(signum).name}:\n"
                                     + proc.communicate(timeout=30)[1][-3000:]) from None
        finally:
            proc.kill()
    assert proc.returncode in (-signum, code), err[-3000:]
    parent, (episode,), client = _mlflow_runs(tmp_path)
    assert parent.info.status == status and episode.info.status == status
    assert signal.Signals(signum).name in parent.data.tags["roboicl.error"] or "KeyboardInterrupt" in \
        parent.data.tags["roboicl.error"]
    # the call the episode made before the signal is in its run, at step 0
    assert [m.step for m in client.get_metric_history(episode.info.run_id, "call/tokens_in")] == [0]
    assert _wandb_exit(_wandb(tmp_path)) == code


def test_a_finished_run_has_per_call_steps_complete_params_artifacts_and_no_wandb_name_clashes(tmp_path):
    with fp.FakeProvider(lifetime_s=200, default=fp.tool_call(hold_still())) as srv:
        out = subprocess.run(_args(tmp_path, *_litellm(srv.url), "video=true"), env=_env(tmp_path), cwd=tmp_path,
                             capture_output=True, text=True, timeout=300)
        calls = len(srv.requests)
    assert out.returncode == 0, out.stderr[-3000:]
    assert calls >= 2
    parent, (episode,), client = _mlflow_runs(tmp_path)
    assert parent.info.status == "FINISHED" and episode.info.status == "FINISHED"
    (row,) = [json.loads(line) for line in (tmp_path / "run" / "results.jsonl").read_text().splitlines()]
    expected = {"embodiment": "toy_arm", "tasks": "reach", "layouts": "0", "seed": "0", "model": f"litellm:{MODEL}",
                **{k: str(row[k]) for k in ("blocks_per_demo", "memory_slots", "horizon")}}
    assert expected.items() <= parent.data.params.items()
    for name in ("call/tokens_in", "call/tokens_cached", "call/cache_hit_rate", "call/latency_s", "call/score"):
        assert [m.step for m in client.get_metric_history(episode.info.run_id, name)] == list(range(calls)), name
    assert [m.step for m in client.get_metric_history(parent.info.run_id, "episode/score")] == [1]
    assert "video.mp4" in {a.path for a in client.list_artifacts(episode.info.run_id)}

    records = _wandb(tmp_path)
    assert _wandb_exit(records) == 0
    history = [{i.key or "/".join(i.nested_key): i.value_json for i in r.history.item}
               for r in records if r.WhichOneof("record_type") == "history"]
    points = [h for h in history if "call/tokens_in" in h]
    assert [int(h["call/index"]) for h in points] == list(range(1, calls + 1))
    assert any(h.get("episode_table/nrows") == "1" for h in history)
    summary = {i.key: i.value_json for r in records if r.WhichOneof("record_type") == "summary" for i in r.summary.update}
    # the count and the table under two names: neither overwrites the other
    assert float(summary["episodes"]) == 1 and not any(k.startswith("episodes/") for h in history for k in h)
    run_id = (tmp_path / "run" / "wandb_run_id").read_text()
    (files,) = (tmp_path / "wandb").glob(f"wandb/offline-run-*-{run_id}/files")
    ours = (tmp_path / "run" / "config.yaml").read_text()
    assert (files / "roboicl-config.yaml").read_text() == ours
    assert not (files / "config.yaml").exists() or (files / "config.yaml").read_text() != ours


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_mlflow_server_from_the_tracking_extra_serves_a_tracked_run_over_its_rest_api(tmp_path):
    out = subprocess.run(_args(tmp_path), env=_env(tmp_path), cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    port = _free_port()
    mlflow = Path(sys.executable).with_name("mlflow")
    server = subprocess.Popen([str(mlflow), "server", "--backend-store-uri", f"sqlite:///{tmp_path / 'mlflow.db'}",
                               "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env={**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"},
                              start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        found = None
        for _ in range(240):
            try:
                with urllib.request.urlopen(f"{base}/api/2.0/mlflow/experiments/get-by-name?experiment_name=faults",
                                            timeout=5) as r:
                    found = json.load(r)
                break
            except OSError:
                if server.poll() is not None:
                    break
                time.sleep(0.5)
        assert found is not None, server.communicate(timeout=10)[0][-3000:] if server.poll() is not None else "no answer"
        body = json.dumps({"experiment_ids": [found["experiment"]["experiment_id"]]}).encode()
        request = urllib.request.Request(f"{base}/api/2.0/mlflow/runs/search", data=body,
                                         headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as r:
            runs = json.load(r)["runs"]
        parent = next(r for r in runs if not any(t["key"] == "mlflow.parentRunId" for t in r["data"].get("tags", [])))
        assert parent["info"]["status"] == "FINISHED" and parent["info"]["run_id"] == (
            tmp_path / "run" / "mlflow_run_id").read_text()
        with urllib.request.urlopen(f"{base}/", timeout=30) as r:  # the UI's page, not a "build missing" stub
            page = r.read().decode()
        assert "<div id=\"root\"" in page or "MLflow" in page
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
