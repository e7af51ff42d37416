"""Every bad command line a user can type ends in one ``roboicl: error:`` line, exit status 2.

Each case runs the real CLI in a subprocess (two at a time). Nothing is recorded or run for a case
the config alone refuses; none prints a traceback or Hydra's multi-line report; none prints a key.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KEY = "sk-test-literal-key-0123456789"

# (command line, text the error line must contain)
CASES = [
    ("shots=-1", "shots=-1 is not valid"),
    ("horizon=0", "horizon=0 is not valid"),
    ("horizon=500", "act tool's limit"),
    ("layouts=0", "layouts=0 is not valid"),
    ("layouts=[-1]", "layout indices >= 0"),
    ("layouts=[0,0]", "names a layout twice"),
    ("tasks=[lift,lift]", "names a task twice"),
    ("+shot=3", "did you mean shots=3?"),
    ("+layout=2", "did you mean layouts=2?"),
    ("seed=-1", "seed=-1 is not valid"),
    ("model=nope", "use one of: litellm, replay, scripted"),
    ("embodiment=nope", "use one of: bimanual, franka"),
    ("task=nope", "unknown task 'nope' for embodiment 'franka'; known tasks: door, lift"),
    ("task=build_tower", "belongs to embodiment 'bimanual'"),
    ("memory=nope", "not a known memory option"),
    ("gate=nope", "not a known gate option"),
    ("memory_slots=0", "memory_slots=0 is not valid"),
    ("shots=1 blocks_per_demo=0", "blocks_per_demo=0 is not valid"),
    ("shots=1 blocks_per_demo=20 memory_slots=12", "image_cap is 50"),
    ("shots=1 blocks_per_demo=12 horizon=50", "need 600 demonstration steps"),
    ("image_cap=0", "image_cap=0 is not valid"),
    ("step_limit=0", "step_limit=0 is not valid"),
    ("max_corrections=-1", "max_corrections=-1 is not valid"),
    ("plan_rows=-1", "plan_rows=-1 is not valid"),
    ("video=maybe", "video=true or video=false"),
    ("window_method=nope shots=1", "use one of uniform"),
    ("budget.max_calls=0", "budget.max_calls=0 is not valid"),
    ("budget.max_cost_usd=-1", "budget.max_cost_usd=-1 is not valid"),
    ("model.noise_m=-1", "must be >= 0"),
    ("model.noise_kind=gauss", "use one of row, target, call"),
    ("model.attentive=yes", "model.attentive='yes'"),
    ("memory=anchored_append memory.tail=0", "memory.tail=0 is not valid"),
    ("+model.nois_m=0.01", "Known options: noise_m=0.0"),
    ("+embodiment.colour=red", "embodiment=franka takes no option colour"),
    ("+memory.tail=3", "memory=anchored takes no option tail"),
    ("gate=jev +gate.thresh=0.5", "Known options: threshold=0.7"),
    (f"model=litellm model.model=openai/gpt-4o model.api_key={KEY}", "model.model is not a setting"),
    ("model=litellm", "OPENAI_API_KEY"),
    ("episodes=2 record", "a command goes first"),
    ("record episodes=0", "episodes=0 is not valid"),
    ("hydra.run.dir={tmp}/afile", "is a file, not a directory"),
    ("shots=1 demo_store={tmp}/afile", "writable directory"),
    ("shots=1 demo_store={tmp}/damaged", "+repair=true"),
    ("export export.format=csv", "export.format='csv' is not valid"),
    ("export export.episodes=0", "export.episodes=0 is not valid"),
    ("export task=lift demo_store={tmp}/empty", "record them with"),
]


def _run(line: str, tmp: Path, n: int) -> subprocess.CompletedProcess:
    args = line.format(tmp=tmp).split()
    if not any(a.startswith("hydra.run.dir=") for a in args):
        args.append(f"hydra.run.dir={tmp}/run{n}")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_API_KEY")}
    return subprocess.run([sys.executable, "-m", "roboicl_core", *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=300)


def test_every_bad_command_line_is_one_error_line_naming_the_fix(tmp_path):
    (tmp_path / "afile").write_text("a file where a directory should be")
    damaged = tmp_path / "damaged" / "franka"
    damaged.mkdir(parents=True)
    (damaged / "lift.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    with ThreadPoolExecutor(2) as pool:
        outs = list(pool.map(lambda c: _run(c[1][0], tmp_path, c[0]), enumerate(CASES)))
    problems = []
    for (line, needle), out in zip(CASES, outs):
        # Progress bars (tqdm) share stderr; everything else is the error line.
        err = [x for x in out.stderr.replace("\r", "\n").splitlines()
               if x.strip() and not x.startswith(("episodes:", "recording "))]
        ok = (out.returncode == 2 and len(err) == 1 and err[0].startswith("roboicl: error: ")
              and needle in err[0] and "Traceback" not in out.stderr and KEY not in out.stderr + out.stdout)
        if not ok:
            problems.append((line, out.returncode, err[-3:]))
    assert not problems, problems
    ran = [CASES[n][0] for n in range(len(CASES)) if list((tmp_path / f"run{n}").glob("episodes/*"))]
    assert not ran, ran  # no refused command line ran an episode


@pytest.mark.parametrize("line", ["shots=1 blocks_per_demo=12 horizon=50", "model=nope"])
def test_a_refused_config_records_nothing(tmp_path, line):
    out = _run(f"{line} demo_store={tmp_path}/store", tmp_path, 0)
    assert out.returncode == 2 and not (tmp_path / "store").exists()
