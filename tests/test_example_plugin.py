"""The installable example plugin (examples/roboicl-example-plugin): a memory selector and a new robot.

Fast tests load it through a fake dist-info (``third_party``); the slow test installs the package
for real (pip, into a ``--target`` directory on ``PYTHONPATH``, so the shared venv is untouched),
lists it and runs ``embodiment=example_arm memory=gripper_events shots=1`` end to end.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from roboicl_core import plugins
from roboicl_core.settings import resolve
from tests.support import EXAMPLE_PLUGIN

ENTRY_POINTS = {"example": "roboicl_example_plugin.plugin", "example_arm": "roboicl_example_plugin.arm_plugin"}
# 192 x 144 keeps the software renderer cheap and is a multiple of the video codec's 16-pixel blocks.
SMALL = ("embodiment.width=192", "embodiment.height=144")


@pytest.fixture
def example(third_party):
    third_party("roboicl-example-plugin", ENTRY_POINTS, EXAMPLE_PLUGIN / "src")
    return plugins.registry()


def composed(*overrides: str) -> dict:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["run_dir=/tmp/roboicl-test", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def test_both_entry_points_register_through_the_same_door(example):
    assert "example_arm" in example.names("embodiment") and "gripper_events" in example.names("memory")
    assert example.task("example_arm", "place_cube").step_limit == 300
    info = {p.name: p for p in plugins.manager().info()}
    arm = info["example_arm"]
    assert not arm.builtin and arm.distribution == "roboicl-example-plugin" and arm.version == "0.1.0"
    assert arm.registers == {"embodiment": ["example_arm"], "task": ["example_arm/place_cube"]}
    assert arm.hooks == ["roboicl_register"]


def test_plugin_config_selects_the_robot_and_its_default_task(example):
    s = resolve(composed("embodiment=example_arm", "memory=gripper_events", "shots=1"), example)
    assert s.embodiment == "example_arm" and [t.name for t in s.tasks] == ["place_cube"]
    assert s.embodiment_options == {"width": 640, "height": 480, "render": True, "ik_iterations": 3}
    assert s.memory == "gripper_events" and (s.blocks_per_demo, s.episode.slots) == (12, 12)


def test_an_episode_runs_through_the_core_executor(example):
    from roboicl_core.episode import EpisodeSettings, run_episode

    arm = example.get("embodiment", "example_arm")(width=64, height=48)
    model = example.get("model", "scripted")()
    selector = example.get("memory", "gripper_events")()
    task = example.task("example_arm", "place_cube")
    try:
        result = run_episode(arm, task, 1, 0, model, selector, EpisodeSettings(slots=12))
    finally:
        arm.close()
    assert result.success and result.score == 100.0
    assert result.stages == ["reach", "grasp", "lift", "place"]
    assert result.horizon == 5 and result.rejected_calls == 0 and result.steps < task.step_limit


def test_the_guides_selector_runs_at_shots_0_with_the_default_image_cap(example):
    from roboicl_core.app import check_before_start
    from roboicl_core.episode import run_episode
    from roboicl_core.evaluate import make_selector

    settings = resolve(composed("embodiment=example_arm", "memory=gripper_events", "shots=0"), example)
    assert (settings.episode.slots, settings.episode.image_cap) == (25, 50)
    check_before_start(settings)  # 2 * 25 LIVE images by its own ImageBudgeted.max_images, not 2 * 25 + 1
    arm = example.get("embodiment", "example_arm")(width=64, height=48)
    task, model = settings.tasks[0], example.get("model", "scripted")()
    try:
        result = run_episode(arm, task, 1, 0, model, make_selector(settings), settings.episode_for(task))
    finally:
        arm.close()
    assert result.success and max(result.images_per_request) <= 50


BARE_SELECTOR = '''
from roboicl_core import hookimpl
from roboicl_core.contracts import MemorySelection


class LatestFew:
    """The guide's selector shape with no image-budget capability: the latest B interactions."""

    name = "latest_few"

    def select(self, interactions, current_step, max_steps, slots):
        n = len(interactions)
        return MemorySelection(shown=tuple(range(max(0, n - slots), n)), stable=())

    def max_shown(self, slots):
        return slots


@hookimpl
def roboicl_register(registrar):
    registrar.memory("latest_few", LatestFew)
'''


def test_a_selector_that_cannot_bound_its_images_is_refused_in_one_line_naming_the_capability(
        third_party, tmp_path, capsys):
    from omegaconf import OmegaConf

    from roboicl_core.app import run_command

    (tmp_path / "bare_selector_plugin.py").write_text(BARE_SELECTOR)
    third_party("bare-selector", {"bare": "bare_selector_plugin"}, tmp_path)
    with pytest.raises(SystemExit) as exit_:
        run_command(OmegaConf.create(composed("embodiment=franka", "memory=latest_few", "shots=0")))
    assert exit_.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("roboicl: error: requests may need 51 images but image_cap is 50")
    assert "give selector 'latest_few' the ImageBudgeted capability (max_images(slots) and " \
           "with_image_budget(images)" in line


def _env(tmp_path, target) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=str(target), ROBOICL_DISABLE_PLUGIN_AUTOLOAD="0", MUJOCO_GL="egl",
               ROBOICL_DEMO_STORE=str(tmp_path / "demos"), LITELLM_LOCAL_MODEL_COST_MAP="True")
    return env


@pytest.mark.slow
def test_installed_example_is_listed_and_runs_end_to_end(tmp_path):
    # Build from a copy: pip builds in the source tree (build/, *.egg-info) and the checkout is shared.
    source = tmp_path / "roboicl-example-plugin"
    shutil.copytree(EXAMPLE_PLUGIN, source,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".pytest_cache"))
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                    str(source)], check=True, timeout=600)
    env = _env(tmp_path, target)

    listed = subprocess.run([sys.executable, "-m", "roboicl_core", "plugins"], capture_output=True,
                            text=True, cwd=tmp_path, env=env, timeout=300)
    assert listed.returncode == 0, listed.stderr
    assert "example  0.1.0  (roboicl-example-plugin)" in listed.stdout
    assert "example_arm  0.1.0  (roboicl-example-plugin)" in listed.stdout
    assert "embodiment: example_arm" in listed.stdout and "memory: gripper_events" in listed.stdout

    run_dir = tmp_path / "run"
    out = subprocess.run(
        [sys.executable, "-m", "roboicl_core", "embodiment=example_arm", "memory=gripper_events", "shots=1",
         "layouts=1", *SMALL, f"hydra.run.dir={run_dir}"],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    (row,) = json.loads((run_dir / "results.json").read_text())["episodes"]
    assert (row["task"], row["memory"], row["shots"], row["blocks_per_demo"]) == ("place_cube", "gripper_events", 1, 12)
    assert row["score"] == 100.0 and row["success"]
    assert (tmp_path / "demos" / "example_arm" / "place_cube.hdf5").exists()  # recorded on first use
    assert "place_cube" in out.stdout

    # The plugin's own tests pass against the installed copy (none skipped: it is installed now).
    own = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
                         capture_output=True, text=True, cwd=source, env=env, timeout=600)
    assert own.returncode == 0, own.stdout[-3000:] + own.stderr[-2000:]
    assert "skipped" not in own.stdout and " passed" in own.stdout

