"""Budgets: model=litellm against the local fake provider on the toy arm; spending stops where it says.

Per episode, ``budget.max_calls``, ``max_input_tokens`` and ``max_cost_usd`` end an episode before the
next call (``ended_by: budget``); ``max_consecutive_refusals`` ends one that moves nothing
(``ended_by: refusals``). Per run, ``run_max_cost_usd`` stops the suite after an episode with one line
saying how to continue, and a rerun with a higher budget resumes where it stopped.

The fake provider reports 1500 input tokens (1024 cached) and 60 output tokens per call; for
``openai/gpt-4o`` litellm prices that from its local cost map at $0.00307 a call.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.artifacts import read_jsonl
from roboicl_core.budget import KNOBS, Budget, RunBudgetReached
from roboicl_core.episode import EpisodeSettings, run_episode
from roboicl_core.evaluate import episode_key, fingerprint, run_suite
from roboicl_core.memory import SELECTORS
from roboicl_core.settings import ConfigError, resolve
from tests.support import fake_provider as fp
from tests.support import toy_plugin

KEY = "sk-test-budget-not-a-real-key-42"
PRICED = "openai/gpt-4o"  # in litellm's local cost map

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")


def _rows(n: int, gripper: float = 1.0, dx: float = 0.0) -> dict:
    rows = np.zeros((n, 7))
    rows[:, 0] = dx
    rows[:, 6] = gripper
    return {"actions": rows.tolist(), "execution_note": "hold" if not dx else "far"}


HOLD = _rows(5)  # executable on the toy arm: five steps of standing still
TOO_FAR = _rows(5, dx=0.5)  # 50 cm per step: always refused by validation


@pytest.fixture(scope="module")
def server():
    with fp.FakeProvider(lifetime_s=300, default=fp.tool_call(HOLD)) as provider:
        yield provider


@pytest.fixture
def srv(server):
    server.reset()
    server.default = fp.tool_call(HOLD)
    yield server
    server.reset()
    server.default = fp.tool_call(HOLD)


@pytest.fixture(scope="module")
def arm():
    from tests.support.toy_arm import ToyArm

    robot = ToyArm()
    yield robot
    robot.close()


def episode(srv, arm, budget: Budget, name: str = "openai/any", step_limit: int = 100, **kw):
    from roboicl_litellm.backend import LiteLLMModel
    from tests.support.toy_arm import REACH_TASK

    model = LiteLLMModel(name, api_base=srv.url + "/v1", api_key=KEY, sleep=lambda s: None)
    settings = EpisodeSettings(slots=5, step_limit=step_limit, horizon=5, budget=budget, **kw)
    return run_episode(arm, REACH_TASK, 0, 0, model, SELECTORS["anchored"](), settings, episode_id="ep")


# ---- per episode ----------------------------------------------------------------------------------


def test_max_calls_stops_an_episode_at_exactly_n_calls(srv, arm):
    result = episode(srv, arm, Budget(max_calls=4))
    assert len(srv.requests) == result.model_calls == 4
    assert (result.ended_by, result.budget_limit) == ("budget", "budget.max_calls")
    assert result.steps == 20 < result.step_limit  # four executed chunks of five, then no fifth call
    assert result.score == 0.0 and not result.success  # the score as it stands


def test_without_a_budget_the_same_episode_runs_to_its_step_limit(srv, arm):
    result = episode(srv, arm, Budget(), step_limit=30)
    assert len(srv.requests) == result.model_calls == 6
    assert (result.ended_by, result.budget_limit, result.steps) == ("step_limit", None, 30)


def test_max_input_tokens_stops_an_episode(srv, arm):
    result = episode(srv, arm, Budget(max_input_tokens=4000))  # 1500 a call: 4500 after three
    assert len(srv.requests) == result.model_calls == 3
    assert result.usage.input_tokens == 4500
    assert (result.ended_by, result.budget_limit) == ("budget", "budget.max_input_tokens")


def test_max_cost_usd_stops_an_episode_at_litellms_price(srv, arm):
    cap = 0.01
    result = episode(srv, arm, Budget(max_cost_usd=cap), name=PRICED)
    per_call = result.usage.cost_usd / result.model_calls
    assert per_call == pytest.approx(476 * 2.5e-6 + 1024 * 1.25e-6 + 60 * 1e-5)  # gpt-4o list prices
    assert result.model_calls == len(srv.requests) == math.ceil(cap / per_call) == 4
    assert result.usage.cost_usd >= cap > (result.model_calls - 1) * per_call
    assert (result.ended_by, result.budget_limit) == ("budget", "budget.max_cost_usd")


def test_an_unpriced_model_is_not_stopped_by_a_cost_budget(srv, arm):
    result = episode(srv, arm, Budget(max_cost_usd=1e-9), step_limit=20)  # openai/any has no price
    assert result.usage.cost_usd is None and result.model_calls == 4
    assert result.ended_by == "step_limit"


def test_an_always_invalid_model_ends_by_refusals(srv, arm):
    srv.default = fp.tool_call(TOO_FAR)
    result = episode(srv, arm, Budget(max_consecutive_refusals=12), max_corrections=2)
    assert len(srv.requests) == result.model_calls == result.rejected_calls == 12
    assert result.safety_holds == 4 and result.executed_chunks == 0 and result.steps == 4
    assert (result.ended_by, result.budget_limit) == ("refusals", "budget.max_consecutive_refusals")


def test_a_text_reply_is_a_refusal_and_a_moving_call_resets_the_count(srv, arm):
    srv.default = fp.tool_call(TOO_FAR)
    srv.script(*[fp.text_only()] * 5, fp.tool_call(HOLD))
    result = episode(srv, arm, Budget(max_consecutive_refusals=6), max_corrections=2)
    # five refusals, one executed chunk (the count starts again), then six refusals in a row
    assert len(srv.requests) == result.model_calls == 5 + 1 + 6
    assert result.executed_chunks == 1 and result.ended_by == "refusals"


# ---- configuration --------------------------------------------------------------------------------


def composed(*overrides: str) -> dict:
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["run_dir=/tmp/roboicl-test", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


LITELLM = ("model=litellm", "model.name=openai/gpt-4o", f"model.api_key={KEY}")


def test_defaults_scripted_unlimited_litellm_finite_and_overridable(litellm):
    scripted = resolve(composed(), plugins.registry()).episode.budget
    assert scripted == Budget(max_consecutive_refusals=12)
    paid = resolve(composed(*LITELLM), plugins.registry()).episode.budget
    assert paid == Budget(max_calls=300, max_cost_usd=5.0, run_max_cost_usd=50.0, max_consecutive_refusals=12)
    off = resolve(composed(*LITELLM, "budget.max_calls=null", "budget.run_max_cost_usd=null"),
                  plugins.registry()).episode.budget
    assert (off.max_calls, off.run_max_cost_usd, off.max_cost_usd) == (None, None, 5.0)


@pytest.mark.parametrize("override,needle", [
    ("budget.max_calls=0", "budget.max_calls=0"),
    ("budget.max_cost_usd=-1", "dollars > 0"),
    ("budget.max_consecutive_refusals=true", "integer >= 1"),
])
def test_bad_budgets_fail_with_the_knob(override, needle):
    with pytest.raises(ConfigError, match=needle):
        resolve(composed(override), plugins.registry())
    with pytest.raises(ConfigError, match="unknown budget knob"):
        resolve({**composed(), "budget": {"max_call": 3}}, plugins.registry())


def test_budgets_change_neither_the_fingerprint_nor_the_run_directory(litellm):
    base = resolve(composed(*LITELLM), plugins.registry())
    raised = resolve(composed(*LITELLM, "budget.max_calls=1000", "budget.max_input_tokens=5",
                              "budget.max_cost_usd=99", "budget.run_max_cost_usd=1000",
                              "budget.max_consecutive_refusals=3"), plugins.registry())
    assert raised.episode.budget != base.episode.budget and fingerprint(raised) == fingerprint(base)
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", return_hydra_config=True)
    excluded = set(cfg.hydra.job.config.override_dirname.exclude_keys)
    assert {f"budget.{k}" for k in KNOBS} <= excluded  # the same command names the same directory


@pytest.fixture(scope="module")
def litellm():
    from roboicl_litellm.backend import load_litellm

    return load_litellm()


# ---- per run ---------------------------------------------------------------------------------------


@pytest.fixture
def toy_suite(third_party, tmp_path, srv, litellm):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)

    def make(*overrides: str):
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=[
                "embodiment=toy_arm", "layouts=3", "step_limit=20", "horizon=5", "video=false",
                *LITELLM, f"model.api_base={srv.url}/v1",
                f"run_dir={tmp_path / 'run'}", f"demo_store={tmp_path / 'demos'}", *overrides,
            ])
        return cfg

    return make


def test_run_max_cost_stops_after_an_episode_and_a_higher_budget_resumes(toy_suite, srv, capsys):
    from roboicl_core.app import BUDGET_EXIT, run_command

    # Four calls an episode at $0.00307: $0.0123 after one episode, $0.0246 after two.
    cfg = toy_suite("budget.run_max_cost_usd=0.02")
    with pytest.raises(SystemExit) as stop:
        run_command(cfg)
    assert stop.value.code == BUDGET_EXIT
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("roboicl:")]
    assert len(err) == 1, err
    assert "budget.run_max_cost_usd=0.02" in err[0] and "1 episode(s) not run" in err[0]
    assert "rerun the same command with a higher budget.run_max_cost_usd" in err[0]
    assert "finished episodes are skipped" in err[0]
    run_dir = Path(cfg.run_dir)
    first = read_jsonl(run_dir / "results.jsonl")
    assert [r["key"] for r in first] == [episode_key("reach", i, 0, 0) for i in (0, 1)]
    assert len(srv.requests) == 8
    assert "Episodes ended by: step_limit 2." in (run_dir / "summary.md").read_text()  # reports written

    # The same budget again runs nothing: the finished episodes already spent it.
    srv.reset()
    with pytest.raises(SystemExit):
        run_command(toy_suite("budget.run_max_cost_usd=0.02"))
    assert srv.requests == [] and len(read_jsonl(run_dir / "results.jsonl")) == 2

    # A higher budget resumes: only the third episode runs.
    capsys.readouterr()
    run_command(toy_suite("budget.run_max_cost_usd=1"))
    rows = read_jsonl(run_dir / "results.jsonl")
    assert [r["key"] for r in rows] == [episode_key("reach", i, 0, 0) for i in (0, 1, 2)]
    assert len(srv.requests) == 4 and len({r["fingerprint"] for r in rows}) == 1
    assert "roboicl:" not in capsys.readouterr().err


def test_results_files_say_how_each_episode_ended(toy_suite, srv):
    cfg = toy_suite("layouts=2", "budget.max_calls=3", "budget.max_consecutive_refusals=2")
    settings = resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())
    srv.script(fp.tool_call(TOO_FAR), fp.text_only())  # layout 0: two refusals; layout 1: holds
    rows = run_suite(settings, progress=False)
    assert [(r["ended_by"], r["budget_limit"], r["model_calls"]) for r in rows] == [
        ("refusals", "budget.max_consecutive_refusals", 2), ("budget", "budget.max_calls", 3)]
    from roboicl_core.report import write_reports

    write_reports(settings.run_dir, plots=False)
    run_dir = Path(settings.run_dir)
    data = json.loads((run_dir / "results.json").read_text())
    assert [e["ended_by"] for e in data["episodes"]] == ["refusals", "budget"]
    assert data["summary"]["ended_by"] == {"budget (budget.max_calls)": 1, "refusals": 1}
    with open(run_dir / "results.csv", newline="") as fh:
        assert [(r["ended_by"], r["budget_limit"]) for r in csv.DictReader(fh)] == [
            ("refusals", "budget.max_consecutive_refusals"), ("budget", "budget.max_calls")]
    md = (run_dir / "summary.md").read_text()
    assert "| ended by |" in md and "Episodes ended by: budget (budget.max_calls) 1, refusals 1." in md
    assert "| budget (budget.max_calls) |" in md and "| refusals |" in md


def test_run_suite_raises_run_budget_reached_with_the_finished_rows(toy_suite, srv):
    cfg = toy_suite("budget.run_max_cost_usd=0.001")  # below one episode
    settings = resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())
    with pytest.raises(RunBudgetReached) as info:
        run_suite(settings, progress=False)
    stop = info.value
    assert (len(stop.rows), stop.left, stop.cap) == (1, 2, 0.001)
    assert stop.spent == pytest.approx(4 * 0.00307) and "\n" not in stop.line()


# ---- the command line ------------------------------------------------------------------------------


@pytest.mark.slow
def test_cli_budget_stop_and_resume_by_rerunning_the_same_command(tmp_path, srv):
    """The real command: exit status 3 and one line; the same command with a higher budget resumes
    in the same run directory (budgets are not part of its name)."""
    env = toy_plugin.toy_env(tmp_path)
    base = [sys.executable, "-m", "roboicl_core", "embodiment=toy_arm", "layouts=2", "step_limit=10",
            "horizon=5", "video=false", "model=litellm", f"model.name={PRICED}",
            f"model.api_base={srv.url}/v1", f"model.api_key={KEY}"]
    out = subprocess.run([*base, "budget.run_max_cost_usd=0.005"], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 3, out.stderr[-3000:]
    lines = [line for line in out.stderr.splitlines() if line.startswith("roboicl:")]
    assert len(lines) == 1 and "higher budget.run_max_cost_usd" in lines[0], out.stderr[-3000:]
    assert "Traceback" not in out.stderr and KEY not in out.stderr + out.stdout
    (results,) = list(tmp_path.glob("runs/**/results.jsonl"))
    assert len(read_jsonl(results)) == 1
    again = subprocess.run([*base, "budget.run_max_cost_usd=5"], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr[-3000:]
    assert list(tmp_path.glob("runs/**/results.jsonl")) == [results]
    assert [r["key"] for r in read_jsonl(results)] == [episode_key("reach", i, 0, 0) for i in (0, 1)]
    assert len(srv.requests) == 4  # two calls per episode, the first episode never re-run
