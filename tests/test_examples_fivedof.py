"""The second third-party plugin (examples/roboicl-fivedof-plugin), installed with pip and driven by the CLI.

A robot the core does not ship (a 5-joint arm with two cameras, its IK the core's position-priority
chain on a site) and a gate: ``task=lift_block`` runs zero-shot, with the gate, and at ``shots=1`` on
a demonstration recorded on first use, and a misspelt or mistyped option of each kind it registers is
one ``roboicl: error:`` line (exit 2) naming the plugin's own file.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support import REPO
from tests.test_example_plugin import _env

PLUGIN = REPO / "examples" / "roboicl-fivedof-plugin"
RUN = ("embodiment=fivedof", "task=lift_block", "layouts=1", "embodiment.width=128", "embodiment.height=96")


@dataclass(frozen=True)
class Cli:
    """``python -m roboicl_core`` in ``tmp``, with the plugin pip-installed into ``tmp/site``."""

    tmp: Path
    env: dict[str, str]

    def __call__(self, *overrides: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "roboicl_core", *overrides], capture_output=True, text=True,
                              cwd=self.tmp, env=self.env, timeout=600)


@pytest.fixture(scope="module")
def cli(tmp_path_factory: pytest.TempPathFactory) -> Cli:
    tmp = tmp_path_factory.mktemp("fivedof")
    # Build from a copy: pip builds in the source tree (build/, *.egg-info) and the checkout is shared.
    source = tmp / "roboicl-fivedof-plugin"
    shutil.copytree(PLUGIN, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(tmp / "site"),
                    str(source)], check=True, timeout=600)
    return Cli(tmp, _env(tmp, tmp / "site"))


def _episode(cli: Cli, name: str, *overrides: str) -> dict:
    run_dir = cli.tmp / name
    out = cli(*RUN, *overrides, f"hydra.run.dir={run_dir}")
    assert out.returncode == 0, out.stderr[-3000:]
    (row,) = json.loads((run_dir / "results.json").read_text())["episodes"]
    return row


@pytest.mark.slow
def test_the_installed_plugin_is_listed_and_runs_its_task_zero_shot_with_its_gate_and_one_shot(cli: Cli) -> None:
    listed = cli("plugins")
    assert listed.returncode == 0, listed.stderr
    assert "fivedof  0.1.0  (roboicl-fivedof-plugin)" in listed.stdout
    assert "embodiment: fivedof" in listed.stdout and "gate: small_steps" in listed.stdout

    zero = _episode(cli, "zero")
    assert (zero["task"], zero["shots"], zero["score"], zero["success"]) == ("lift_block", 0, 100.0, True)
    assert zero["stages"] == ["reach", "grasp", "lift"] and zero["rejected_calls"] == 0

    gated = _episode(cli, "gated", "gate=small_steps", "plan_rows=10")
    assert gated["gate"] == "small_steps" and gated["success"] and gated["score"] == 100.0
    assert gated["gate_approvals"] > 0 and gated["reused_steps"] > 0 and gated["model_calls"] < zero["model_calls"]

    one = _episode(cli, "one", "shots=1")
    assert (one["shots"], one["blocks_per_demo"], one["score"], one["success"]) == (1, 12, 100.0, True)
    assert (cli.tmp / "demos" / "fivedof" / "lift_block.hdf5").exists()  # recorded on first use

    # The plugin's own tests (contract, expert, bounds, gate) pass against the installed copy.
    own = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"], capture_output=True,
                         text=True, cwd=cli.tmp / "roboicl-fivedof-plugin", env=cli.env, timeout=600)
    assert own.returncode == 0 and " passed" in own.stdout, own.stdout[-3000:] + own.stderr[-2000:]


ARM_FILE, GATE_FILE = "roboicl_fivedof_plugin/arm.py", "roboicl_fivedof_plugin/gate.py"
#: (overrides, what the one error line must name)
REFUSED = [
    (["+embodiment.widht=1"], [ARM_FILE, "takes no option widht", "embodiment.width"]),
    (["embodiment.width=abc"], [ARM_FILE, "declares width: int"]),
    (["embodiment.render=maybe"], [ARM_FILE, "declares render: bool"]),
    (["gate=small_steps", "+gate.max_stp_m=1"], [GATE_FILE, "takes no option max_stp_m", "gate.max_step_m"]),
    (["gate=small_steps", "gate.max_step_m=abc"], [GATE_FILE, "declares max_step_m: float"]),
    (["gate=small_steps", "gate.allow_gripper_change=maybe"], [GATE_FILE, "declares allow_gripper_change: bool"]),
    (["gate=small_steps", "gate.max_step_m=-1"], [GATE_FILE, "must be positive"]),  # the factory's own check
    # Without "+", Hydra refuses a key its generated group lacks before any factory is consulted: the
    # line suggests the known option but cannot name the plugin's file.
    (["embodiment.widht=1"], ["did you mean embodiment.width"]),
    (["gate=small_steps", "gate.max_stp_m=1"], ["did you mean gate.max_step_m"]),
    (["task=lift_blok"], ["did you mean task=lift_block", "known tasks: lift_block"]),
]


@pytest.mark.slow
@pytest.mark.parametrize(("overrides", "names"), REFUSED, ids=[" ".join(o) for o, _ in REFUSED])
def test_a_misspelt_or_mistyped_option_of_each_kind_is_one_line_naming_its_file(
        cli: Cli, overrides: list[str], names: list[str]) -> None:
    out = cli(*RUN, *overrides, f"hydra.run.dir={cli.tmp / 'refused'}")
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr[-3000:]
    assert lines[0].startswith("roboicl: error:")
    for name in names:
        assert name.lower() in lines[0].lower(), lines[0]
    assert not (cli.tmp / "refused" / "results.json").exists()
