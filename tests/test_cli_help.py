"""The command line explains itself: each command's --help, shell completion after a command, did-you-mean.

Every case runs the real CLI in a subprocess (completion through bash and the script that
``-sc install=bash`` prints), as a user's shell would.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest
from hydra import compose, initialize_config_module

from roboicl_core import plugins
from tests.support import REPO

ENV = {**{k: v for k, v in os.environ.items() if not k.endswith("_API_KEY")}, "MUJOCO_GL": "egl",
       "LITELLM_LOCAL_MODEL_COST_MAP": "True"}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "roboicl_core", *args], capture_output=True, text=True,
                          cwd=REPO, env=ENV, timeout=300)


def _config(*overrides: str):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        return compose("config", overrides=list(overrides))


def _tasks(embodiment: str) -> list[str]:
    return sorted(t.name for t in plugins.registry().tasks_for(embodiment))


#: (command, what its page must hold besides a usage line, an example and where output goes)
PAGES = {
    "run": ["shots=0", "memory_slots=auto", "model.noise_m=0.0", "budget.max_cost_usd=null", "runs/"],
    "record": ["episodes=3", "+append=true", "+repair=true", "demo_store=", ".hdf5"],
    "export": ["export.format=lerobot", "export.out=null", "exports/"],
    "report": ["RUN_DIR", "summary.md", "comparison.md"],
    "view": ["--serve", "--port", "SWEEP_DIR", "comparison.html", "viewer.html"],
    "plugins": ["registers"],
}


@pytest.fixture(scope="module")
def pages() -> dict[str, subprocess.CompletedProcess]:
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(PAGES, pool.map(lambda c: _cli(c, "--help"), PAGES)))


@pytest.mark.parametrize("command", list(PAGES))
def test_each_command_has_its_own_help_page_with_its_knobs_an_example_and_its_output(pages, command):
    out = pages[command]
    assert out.returncode == 0, out.stderr[-2000:]
    page = out.stdout
    assert page.startswith("usage: python -m roboicl_core "), page[:200]
    assert f"  python -m roboicl_core {command if command != 'run' else ''}".rstrip() in page  # an example
    assert "\nexamples:\n" in page and "\noutput:\n" in page
    for needle in PAGES[command]:
        assert needle in page, (command, needle)
    if command in ("record", "export"):  # another command's knobs are not this one's
        assert "shots=" not in page and "model." not in page


def test_the_knob_lists_come_from_the_config_so_every_setting_of_a_command_is_on_its_page(pages):
    cfg = _config()
    run_page, export_page = pages["run"].stdout, pages["export"].stdout
    for key in cfg:
        if key in ("command", "episodes", "export", "run_dir"):
            continue
        assert f"{key}=" in run_page or f"{key}." in run_page, key
    for key in cfg.export:
        assert f"export.{key}=" in export_page, key
    litellm = _cli("run", "model=litellm", "--help")
    assert litellm.returncode == 0
    for key in _config("model=litellm").model:
        if key != "backend":
            assert f"model.{key}=" in litellm.stdout, key
    assert "model.noise_m" not in litellm.stdout


def test_a_help_page_never_shows_a_literal_key():
    out = _cli("run", "model=litellm", "model.api_key=sk-literal-help-key-0123456789", "--help")
    assert out.returncode == 0 and "sk-literal-help-key" not in out.stdout + out.stderr


def _complete(line: str) -> list[str]:
    """What bash offers for ``line`` (cursor at its end) with the script ``-sc install=bash`` prints."""
    words = shlex.split(line) + ([""] if line.endswith(" ") else [])
    script = _cli("-sc", "install=bash")
    assert script.returncode == 0, script.stderr[-2000:]
    program = f"{sys.executable} -m roboicl_core "
    full = program + line
    bash = (f'{script.stdout}\nCOMP_LINE={shlex.quote(full)}; COMP_POINT=${{#COMP_LINE}}; '
            f'COMP_WORDS=({" ".join(shlex.quote(w) for w in [sys.executable, "-m", "roboicl_core", *words])}); '
            f'COMP_CWORD=$(( ${{#COMP_WORDS[@]}} - 1 )); _roboicl_complete; printf "%s\\n" "${{COMPREPLY[@]}}"')
    out = subprocess.run([shutil.which("bash") or "/bin/bash", "-c", bash], capture_output=True, text=True,
                         cwd=REPO, env=ENV, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return sorted(x for x in out.stdout.splitlines() if x)


def test_completion_after_a_command_offers_only_the_selected_embodiments_tasks():
    with ThreadPoolExecutor(2) as pool:
        franka, bimanual, first, record = pool.map(_complete, [
            "export embodiment=franka task=", "embodiment=bimanual task=", "re", "record "])
    assert franka == [f"task={t}" for t in _tasks("franka")]
    assert bimanual == [f"task={t}" for t in _tasks("bimanual")]
    assert first == ["record", "report"]  # the first word offers the commands
    assert "episodes=" in record and "shots=" not in record  # after a command: that command's knobs


def _error(line: str) -> str:
    out = _cli(*line.split(), "hydra.run.dir=/nonexistent/never-created")
    lines = [x for x in out.stderr.splitlines() if x.strip()]
    assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("roboicl: error: "), out.stderr[-2000:]
    return lines[0]


DID_YOU_MEAN = [
    ("task=lifft", "did you mean task=lift?"),  # a misspelt task (the registry)
    ("tasks=[lifft,stack]", "did you mean lift?"),  # a misspelt task in a suite (the registry)
    ("model.nois_m=0.01", "did you mean model.noise_m?"),  # a misspelt option of the selected plugin
    ("+model.nois_m=0.01", "did you mean model.noise_m?"),  # the same added with + (the factory's signature)
    ("shot=3", "did you mean shots=3?"),  # a misspelt top-level key
    ("memory=anchord", "did you mean memory=anchored?"),  # a misspelt group option
    ("export export.formt=robomimic", "did you mean export.format?"),
]


@pytest.mark.parametrize("line,suggestion", DID_YOU_MEAN)
def test_a_misspelt_name_is_answered_with_the_closest_one(line, suggestion):
    assert suggestion in _error(line).lower()


def test_an_unknown_task_lists_only_the_selected_embodiments_tasks():
    error = _error("task=lifft")
    listed = error.split("known tasks: ")[1].rstrip(".").split(", ")
    assert listed == _tasks("franka")


@pytest.mark.parametrize("line,hint", [
    ("model.name=gpt-4o", "model.name is an option of model=litellm, the model string it serves; add model=litellm"),
    ("model.api_base=http://localhost:8000/v1", "model.api_base is an option of model=litellm"),
    ("memory.tail=3", "memory.tail is an option of memory=anchored_append"),
])
def test_a_knob_of_another_plugin_names_the_option_that_takes_it(line, hint):
    assert hint in _error(line)


def test_the_general_help_points_to_each_commands_page_the_sweep_page_and_completion():
    out = _cli("--help")
    assert out.returncode == 0
    for needle in ("COMMAND --help", "view SWEEP_DIR", "-sc install=bash"):
        assert needle in out.stdout, needle
