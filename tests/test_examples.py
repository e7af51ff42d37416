"""The everyday examples in examples/ run as documented (none of them needs a network or a key)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import pytest

from tests.support import REPO

EXAMPLES = REPO / "examples"
KEYS = ("OPENAI_API_KEY", "ANTHROPIC_API_KEY", "GEMINI_API_KEY", "OPENROUTER_API_KEY")


def _env(tmp_path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in KEYS}
    env.update(MUJOCO_GL="egl", LITELLM_LOCAL_MODEL_COST_MAP="True", ROBOICL_DISABLE_PLUGIN_AUTOLOAD="1",
               ROBOICL_DEMO_STORE=str(tmp_path / "demos"), PYTHON=sys.executable, **extra)
    return env


def _run(args: list[str], tmp_path, timeout: int = 120, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, cwd=tmp_path, env=_env(tmp_path, **extra),
                          timeout=timeout)


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_zero_shot_without_a_key_says_which_to_export_and_exits_0(tmp_path):
    out = _run([sys.executable, str(EXAMPLES / "zero_shot_real_provider.py"), "layouts=3"], tmp_path)
    assert out.returncode == 0, out.stderr
    assert "needs $OPENAI_API_KEY" in out.stdout and "nothing was run" in out.stdout
    out = _run([sys.executable, str(EXAMPLES / "zero_shot_real_provider.py"), "anthropic/claude-sonnet-4-5"],
               tmp_path)
    assert out.returncode == 0 and "needs $ANTHROPIC_API_KEY" in out.stdout
    assert not (tmp_path / "runs").exists()


def test_zero_shot_command_is_the_documented_one(monkeypatch):
    zs = _module("zero_shot_real_provider")
    for key in KEYS:
        monkeypatch.delenv(key, raising=False)
    cmd = zs.command("anthropic/claude-sonnet-4-5", ["layouts=3"])
    assert cmd[1:] == ["-m", "roboicl_core", "embodiment=franka", "task=lift", "shots=0", "layouts=1",
                       "model=litellm", "model.name=anthropic/claude-sonnet-4-5", "layouts=3"]
    assert zs.missing_key("openai/gpt-4.1-mini", []) == "OPENAI_API_KEY"
    assert zs.missing_key("openai/gpt-4.1-mini", ["model.api_key_env=MY_KEY"]) is None
    assert zs.missing_key("hosted_vllm/Qwen2.5-VL-72B", ["model.api_base=http://localhost:8000/v1"]) is None
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    assert zs.missing_key("openai/gpt-4.1-mini", []) is None


def test_import_robomimic_builds_a_train_bundle_and_fills_a_store(tmp_path):
    from roboicl_core.demo_store import DemoStore
    from roboicl_franka.embodiment import franka_spec

    store = tmp_path / "store"
    out = _run([sys.executable, str(EXAMPLES / "import_robomimic.py"), "--store", str(store)], tmp_path)
    assert out.returncode == 0, out.stderr
    assert "wrote a tiny robomimic file" in out.stdout
    assert out.stdout.count("targets from next_observation") == 2
    assert "TRAIN bundle for franka/lift: K=2 x J=5 windows of H=5 rows, 20 observation images" in out.stdout
    assert "appended 2 demonstrations" in out.stdout
    demos = DemoStore(store).load("franka", "lift", franka_spec(), 2)  # content hashes checked
    assert [d.meta["importer"] for d in demos] == ["robomimic", "robomimic"]
    assert all(d.actions.shape[1] == 7 and sorted(d.frames) == ["robot0_eye_in_hand", "third_person"]
               for d in demos)


def test_import_robomimic_names_a_missing_file(tmp_path):
    out = _run([sys.executable, str(EXAMPLES / "import_robomimic.py"), str(tmp_path / "nope.hdf5")], tmp_path)
    assert out.returncode != 0 and "no robomimic file" in out.stderr


def test_rebuild_report_refuses_a_directory_without_results(tmp_path):
    out = _run(["bash", str(EXAMPLES / "rebuild_report.sh"), str(tmp_path)], tmp_path)
    assert out.returncode == 2 and "holds no results.jsonl" in out.stderr
    out = _run(["bash", str(EXAMPLES / "rebuild_report.sh")], tmp_path)
    assert out.returncode == 2 and "no run under runs/" in out.stderr


@pytest.mark.slow
def test_multirun_ablation_then_rebuild_report(tmp_path):
    sweep = tmp_path / "sweep"
    out = _run(["bash", str(EXAMPLES / "multirun_ablation.sh"), "layouts=1", "embodiment.width=128",
                "embodiment.height=96", "video=false", f"hydra.sweep.dir={sweep}"], tmp_path, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    jobs = sorted(p.parent for p in sweep.glob("*/results.jsonl"))
    assert [j.name.split("memory=")[1].split(",")[0] for j in jobs] == ["anchored", "anchored_append", "first_recent"]
    table = (sweep / "comparison.md").read_text()
    assert "| anchored |" in table and "| first_recent |" in table and "| anchored_append |" in table

    for stale in (sweep / "comparison.md", *(j / "summary.md" for j in jobs), jobs[0] / "results.csv"):
        stale.unlink()
    out = _run(["bash", str(EXAMPLES / "rebuild_report.sh"), str(sweep)], tmp_path)
    assert out.returncode == 0, out.stderr
    assert (sweep / "comparison.md").read_text() == table
    assert all((j / "summary.md").exists() for j in jobs) and (jobs[0] / "results.csv").exists()
    assert "Overall" in (jobs[0] / "summary.md").read_text()

    (jobs[1] / "summary.md").unlink()
    out = _run(["bash", str(EXAMPLES / "rebuild_report.sh"), str(jobs[1])], tmp_path)
    assert out.returncode == 0 and (jobs[1] / "summary.md").exists()
