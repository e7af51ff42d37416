"""The same seed gives byte-identical requests, replies and receipts (timings aside).

Every number a model reads is written with a fixed precision, so two runs of one suite agree on
every file of every episode directory; only wall-clock fields (latencies) may differ.
"""

from __future__ import annotations

import json
from pathlib import Path

from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.evaluate import run_suite
from roboicl_core.settings import resolve
from tests.support import toy_plugin

TIMING_KEYS = {"latency_s", "api_seconds", "wall_seconds", "seconds", "gate_seconds"}


def _settings(run_dir: Path, demos: Path):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=[
            "embodiment=toy_arm", "layouts=[0,1]", "video=false", "model.noise_m=0.003",
            f"run_dir={run_dir}", f"demo_store={demos}",
        ])
    return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def _normalised(path: Path) -> str:
    text = path.read_text()
    if path.name.startswith("reply") or path.parent.name == "replies":
        return json.dumps(_without_timings(json.loads(text)), sort_keys=True)
    return text


def test_two_runs_of_one_seed_write_identical_episode_files(third_party, tmp_path):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    for name in ("a", "b"):
        run_suite(_settings(tmp_path / name, tmp_path / "demos"), progress=False)
    a, b = tmp_path / "a" / "episodes", tmp_path / "b" / "episodes"
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b and any(p.name == "receipts.jsonl" for p in files_a)
    assert any(p.parent.name == "requests" for p in files_a)
    for rel in files_a:
        assert _normalised(a / rel) == _normalised(b / rel), f"{rel} differs between two runs of one seed"
    receipts = (a / files_a[0].parts[0] / "receipts.jsonl").read_text()
    # Six decimals at most in every number of a receipt (no 17-digit float reprs).
    for number in __import__("re").findall(r"-?\d+\.\d+(?:e-?\d+)?", receipts):
        mantissa = number.split("e")[0]
        assert len(mantissa.split(".")[1]) <= 6 or "e" in number, number
