"""``concurrency`` > 1: episodes run in worker processes and agree with a sequential run."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.evaluate import run_suite
from roboicl_core.settings import resolve
from tests.support import toy_plugin

SAME = ("key", "score", "success", "model_calls", "steps", "tokens_in", "rejected_calls", "ended_by")


def _settings(run_dir: Path, demos: Path, concurrency: int):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=[
            "embodiment=toy_arm", "layouts=[0,1,2]", "video=false", "model.noise_m=0.003", "shots=1",
            "blocks_per_demo=2", "horizon=2",
            f"concurrency={concurrency}", f"run_dir={run_dir}", f"demo_store={demos}",
        ])
    return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


def _files(run_dir: Path) -> dict[str, str]:
    paths = [*run_dir.glob("episodes/*/requests/*.json"), *run_dir.glob("episodes/*/receipts.jsonl"),
             *run_dir.glob("episodes/*/spec.json")]
    return {str(p.relative_to(run_dir)): p.read_text() for p in paths}


def test_episodes_in_worker_processes_match_a_sequential_run(third_party, tmp_path, monkeypatch):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    # Spawned workers start from the environment: they find the toy plugin through PYTHONPATH.
    site = tmp_path / f"site-{toy_plugin.DIST}"
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), str(toy_plugin.ROOT),
                                                      os.environ.get("PYTHONPATH", "")]))
    seq = run_suite(_settings(tmp_path / "seq", tmp_path / "demos", 1), progress=False)
    par = run_suite(_settings(tmp_path / "par", tmp_path / "demos", 2), progress=False)
    pick = lambda rows: sorted(tuple(r[k] for k in SAME) for r in rows)  # noqa: E731
    assert pick(seq) == pick(par) and len(par) == 3
    on_disk = [json.loads(line) for line in (tmp_path / "par" / "results.jsonl").read_text().splitlines()]
    assert pick(on_disk) == pick(par)  # the driver wrote one line per episode
    a, b = _files(tmp_path / "seq"), _files(tmp_path / "par")
    assert a.keys() == b.keys() and len(a) >= 9
    assert [k for k in a if a[k] != b[k]] == []
    # Resuming at another concurrency finds every episode done (concurrency is not in the fingerprint).
    again = run_suite(_settings(tmp_path / "par", tmp_path / "demos", 1), progress=False)
    assert pick(again) == pick(par)


def test_a_model_object_cannot_be_shared_with_worker_processes(tmp_path):
    settings = resolve(OmegaConf.to_container(_compose(tmp_path), resolve=True), plugins.registry())
    with pytest.raises(ValueError, match="model=None and gate=None"):
        run_suite(settings, progress=False, model=object())


def _compose(tmp_path):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        return compose("config", overrides=["layouts=2", "concurrency=2", f"run_dir={tmp_path}"])


def test_a_provider_error_crosses_from_a_worker_process_intact():
    import pickle

    from roboicl_core.provider_kit import ProviderError

    error = pickle.loads(pickle.dumps(ProviderError("down", kind="server", retryable=True, attempts=3, status=503)))
    assert (str(error), error.kind, error.retryable, error.attempts, error.status) == ("down", "server", True, 3, 503)
