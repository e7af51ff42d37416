"""Hydra composition, settings resolution and the checks that run before anything starts."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.settings import ConfigError, resolve
from tests.support import EXAMPLE_PLUGIN, REPO


def composed(*overrides: str) -> dict:
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["run_dir=/tmp/roboicl-test", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def test_defaults_compose_to_the_main_job():
    cfg = composed()
    s = resolve(cfg, plugins.registry())
    assert s.embodiment == "franka" and s.model == "scripted" and s.memory == "anchored"
    assert [t.name for t in s.tasks] == ["lift"]
    assert s.shots == 0 and s.episode.slots == 25 and s.episode.image_cap == 50 and s.episode.horizon == "auto"


@pytest.mark.parametrize("shots,j,b", [(0, 12, 25), (1, 12, 12), (2, 5, 5), (3, 5, 5)])
def test_auto_context_allocation_follows_the_paper(shots, j, b):
    s = resolve(composed(f"shots={shots}"), plugins.registry())
    assert (s.blocks_per_demo, s.episode.slots) == (j, b)


def test_explicit_knobs_win():
    s = resolve(composed("shots=1", "blocks_per_demo=8", "memory_slots=16", "task=stack",
                         "layouts=[3,5]", "memory=first_recent"), plugins.registry())
    assert (s.blocks_per_demo, s.episode.slots, s.layouts) == (8, 16, (3, 5))
    assert s.tasks[0].name == "stack" and s.memory == "first_recent"


@pytest.mark.parametrize("override,needle", [
    ("horizon=500", "act tool's limit"),
    ("horizon=0", "horizon=0 is not valid"),
    ("shots=-1", "shots=-1"),
    ("layouts=0", "layouts=0"),
    # Settings that would silently do nothing, or run an episode twice.
    ("+shot=3", "unknown setting 'shot'; did you mean shots=3?"),
    ("+layout=2", "did you mean layouts=2?"),
    ("layouts=[0,0]", "names a layout twice"),
    ("tasks=[lift,lift]", "names a task twice"),
])
def test_bad_knobs_fail_with_the_fix(override, needle):
    with pytest.raises(ConfigError, match=re.escape(needle)):
        resolve(composed(override), plugins.registry())


def test_unknown_embodiment_lists_known_ones():
    with pytest.raises(LookupError, match="known embodiments: .*franka"):
        resolve({**composed(), "embodiment": {"name": "nope"}}, plugins.registry())


def test_plugin_config_appears_without_editing_core(third_party):
    third_party("roboicl-example-plugin", {"example": "roboicl_example_plugin.plugin"},
                EXAMPLE_PLUGIN / "src")
    cfg = composed("memory=gripper_events")
    assert cfg["memory"] == {"name": "gripper_events", "threshold": 0.5}
    s = resolve(cfg, plugins.registry())
    assert s.memory == "gripper_events" and s.memory_options == {"threshold": 0.5}


def _cli(*args: str, timeout: int = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "roboicl_core", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout)


def test_cli_unknown_model_names_known_models():
    out = _cli("model=nope")
    assert out.returncode != 0
    assert "scripted" in out.stderr  # Hydra lists the available options of the group


def test_cli_prints_composed_config():
    out = _cli("--cfg", "job", "shots=3")
    assert out.returncode == 0, out.stderr
    assert "shots: 3" in out.stdout and "name: franka" in out.stdout


def test_cli_refuses_impossible_image_budget(tmp_path):
    out = _cli("shots=1", "blocks_per_demo=20", "memory_slots=12", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 2
    assert "image" in out.stderr and "50" in out.stderr


def test_several_tasks_in_one_suite():
    s = resolve(composed("tasks=[stack,door]"), plugins.registry())
    assert [t.name for t in s.tasks] == ["stack", "door"]
    s = resolve(composed("tasks=all"), plugins.registry())
    assert {t.name for t in s.tasks} == {"lift", "stack", "pick_place_can", "nut_assembly_square", "door"}
    with pytest.raises(LookupError, match="known tasks"):
        resolve(composed("tasks=[lift,nope]"), plugins.registry())


def test_cli_refuses_unbounded_memory_that_cannot_fit(tmp_path):
    out = _cli("memory=full", "shots=1", f"hydra.run.dir={tmp_path}")
    assert out.returncode == 2
    assert "unbounded" in out.stderr and "memory=anchored" in out.stderr
    assert "Traceback" not in out.stderr


def test_cli_reports_an_unreachable_provider_in_one_line(tmp_path):
    out = _cli("model=litellm", "model.name=openai/x", "model.api_base=http://127.0.0.1:9/v1",
               "model.api_key=sk-local-test-key-123", "model.max_attempts=1", "layouts=1",
               f"hydra.run.dir={tmp_path}", timeout=300)
    assert out.returncode == 2
    assert "the run stopped" in out.stderr and "rerun the same command" in out.stderr
    assert "Traceback" not in out.stderr and "sk-local-test-key-123" not in out.stderr


def test_window_method_changes_the_resume_fingerprint():
    from roboicl_core.evaluate import fingerprint

    base = resolve(composed("shots=3"), plugins.registry())
    same = resolve(composed("shots=3", "window_method=uniform"), plugins.registry())
    other = resolve(composed("shots=3", "window_method=gripper_events"), plugins.registry())
    assert fingerprint(base) == fingerprint(same) != fingerprint(other)


def test_shot_scaling_preset_uses_gripper_event_windows_like_the_paper():
    s = resolve(composed("experiment=shot_scaling", "shots=3"), plugins.registry())
    assert (s.episode.horizon, s.blocks_per_demo, s.episode.slots) == (15, 5, 5)
    assert s.window_method == "gripper_events"


def test_cli_reports_a_damaged_demonstration_store_in_one_line(tmp_path):
    store = tmp_path / "demos"
    (store / "franka").mkdir(parents=True)
    (store / "franka" / "lift.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)  # truncated
    out = _cli("shots=1", "layouts=1", f"demo_store={store}", f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2, out.stderr[-2000:]
    err = [line for line in out.stderr.strip().splitlines() if not line.startswith("episodes:")]  # tqdm
    assert len(err) == 1 and err[0].startswith("roboicl: error: ") and "damaged" in err[0], err
    assert f"rm '{store / 'franka' / 'lift.hdf5'}'" in err[0] and "Traceback" not in out.stderr


@pytest.mark.parametrize("code", ["ENOSPC", "EROFS", "EACCES"])
def test_a_full_or_read_only_disk_during_a_run_is_one_line_naming_the_fix(code, capsys):
    import errno

    from roboicl_core.app import UserError, _user_errors

    with pytest.raises(UserError) as info:
        with _user_errors("/runs/x"):
            raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)), "/runs/x/results.jsonl")
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("roboicl: error: cannot write at /runs/x/results.jsonl") and "hydra.run.dir" in line
    with pytest.raises(OSError):  # anything else is a bug and keeps its traceback
        with _user_errors("/runs/x"):
            raise OSError(errno.EBADF, "Bad file descriptor")


def test_cli_record_repair_keeps_good_demonstrations_in_one_line(tmp_path):
    store = tmp_path / "demos"
    (store / "franka").mkdir(parents=True)
    path = store / "franka" / "lift.hdf5"
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)  # truncated beyond rescue
    out = _cli("shots=1", "layouts=1", f"demo_store={store}", f"hydra.run.dir={tmp_path / 'run'}")
    assert "+repair=true" in out.stderr  # the one-line error names the repair command
    out = _cli("record", "task=lift", "episodes=0", "+repair=true", f"demo_store={store}",
               f"hydra.run.dir={tmp_path / 'rec'}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "kept 0 demonstrations, dropped (whole file)" in out.stdout
    assert path.with_name("lift.hdf5.damaged").exists() and "Traceback" not in out.stderr


def test_windows_longer_than_any_demonstration_are_refused_before_recording(tmp_path):
    store = tmp_path / "demos"
    out = _cli("shots=1", "blocks_per_demo=12", "horizon=50", "layouts=1", f"demo_store={store}",
               f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("roboicl: error: blocks_per_demo=12 windows of horizon=50 need 600") and "lower" in line
    assert not store.exists()  # nothing was recorded


def test_help_starts_with_roboicls_usage_and_lists_every_command():
    out = _cli("--help")
    assert out.returncode == 0 and out.stdout.startswith("RoboICL:")
    for command in ("run (default)", "record", "report RUN_DIR", "view RUN_DIR", "plugins", "concurrency=N"):
        assert command in out.stdout
    assert "== Configuration groups ==" in out.stdout and "is powered by Hydra" not in out.stdout


def test_provider_rate_limits_are_the_runs_not_a_backend_option():
    s = resolve(composed("model=litellm", "model.max_requests_per_minute=60"), plugins.registry())
    assert s.rate_limits == {"max_requests_per_minute": 60, "max_tokens_per_minute": None}
    assert not set(s.rate_limits) & set(s.model_options)
    with pytest.raises(ConfigError, match="max_tokens_per_minute=0"):
        resolve(composed("model=litellm", "model.max_tokens_per_minute=0"), plugins.registry())


def test_a_run_refused_for_other_settings_leaves_the_directorys_config_as_it_was(tmp_path):
    run = tmp_path / "run"
    first = _cli("layouts=1", "step_limit=10", "video=false", f"hydra.run.dir={run}")
    assert first.returncode == 0, first.stderr[-2000:]
    before = (run / "config.yaml").read_text()
    other = _cli("layouts=1", "step_limit=10", "video=false", "max_corrections=1", f"hydra.run.dir={run}")
    assert other.returncode == 2 and "other settings" in other.stderr
    assert (run / "config.yaml").read_text() == before and "max_corrections: 2" in before
