"""Provider faults the accounting and the clock must survive, against a real HTTP server on 127.0.0.1.

``model=litellm`` talks to ``fake_provider.FakeProvider`` through litellm, unchanged.

* Usage figures no provider should report (negative, NaN, infinite, 10^15 tokens, a string): the act
  that came with them still executes, the episode cost limit (``budget.max_cost_usd``) and the run
  cost limit (``budget.run_max_cost_usd``) still stop spending, and every reply record says the usage
  was invalid. Before, a negative count made a run total "$-1799.99" and NaN threw the act away.
* A provider that trickles its reply one byte every 0.2 s: ``model.timeout_s=3`` ends the attempt
  within twice that (before, each byte restarted the read timeout and one call took ~120 s), and a
  timed-out attempt is retried like any other transient fault.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.artifacts import EpisodeArtifacts, read_jsonl
from roboicl_core.budget import Budget, RunBudgetReached, run_cost
from roboicl_core.episode import EpisodeSettings, run_episode
from roboicl_core.evaluate import run_suite
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import RequestBuilder
from roboicl_core.settings import resolve
from tests.support import fake_provider as fp
from tests.support import icl_helpers as h
from tests.support import toy_plugin

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning",
                                        "ignore:.*PydanticSerializationUnexpectedValue.*:UserWarning",
                                        "ignore:Pydantic serializer warnings:UserWarning")

KEY = "sk-faults-provider-not-a-real-key-7"
PRICED = "openai/gpt-4o"  # in litellm's local cost map: budgets in dollars bind
#: No call costs this much; an accounting that says otherwise believed a provider it should not have.
PLAUSIBLE_USD = 10.0

#: Usage figures no provider should report, as the Chat Completions wire format names them.
INVALID = {
    # with no breakdown of the input, litellm prices this at $-1799.99 for gpt-4o
    "negative": {"prompt_tokens": -719_996_000, "prompt_tokens_details": None},
    "nan": {"prompt_tokens": math.nan},
    "inf": {"completion_tokens": math.inf},
    "huge": {"prompt_tokens": 10**15},
    "string": {"prompt_tokens": "lots"},
}
#: The same figures in the other two wire formats' names.
RENAMED = {"prompt_tokens": "input_tokens", "completion_tokens": "output_tokens",
           "prompt_tokens_details": "input_tokens_details"}
#: What the rest of each reply's usage block says: nothing cached, so litellm prices every input token.
UNCACHED = fp.Usage(cached_tokens=0)


#: Five executable steps of standing still on the toy arm (gripper open).
HOLD = {"actions": np.tile([0.0] * 6 + [1.0], (5, 1)).tolist(), "execution_note": "hold still"}
#: (api_mode, model): litellm's three wire formats, each priced in its local cost map.
WIRE_FORMATS = [("chat", PRICED), ("responses", PRICED), ("chat", "anthropic/claude-sonnet-4-5")]


@pytest.fixture(scope="module")
def server():
    with fp.FakeProvider(lifetime_s=600) as provider:
        yield provider


@pytest.fixture
def srv(server):
    """The module's provider with nothing recorded or queued, answering HOLD unless a test says otherwise."""
    return server.fresh(fp.tool_call(HOLD))


def _model(srv, name: str = PRICED, **kw):
    from roboicl_litellm.backend import LiteLLMModel

    kw.setdefault("api_base", srv.url if name.startswith("anthropic/") else srv.url + "/v1")
    return LiteLLMModel(name, api_key=KEY, sleep=kw.pop("sleep", lambda s: None), **kw)


def _replies(episode_dir: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((episode_dir / "replies").glob("*.json"))]


def _says_invalid(reply: dict, figure: str) -> bool:
    note = reply["usage"].get("note") or ""
    return "invalid" in note and figure in note


def _sane(cost: float | None) -> bool:
    return cost is not None and math.isfinite(cost) and 0.0 < cost < PLAUSIBLE_USD


# ---- invalid usage: one call, each wire format ---------------------------------------------------------


@pytest.fixture(scope="module")
def request_():
    spec = h.bimanual_spec()
    builder = RequestBuilder(spec, h.toy_task(spec, 100), 15, train=None, runtime_calibration=h.calibration(),
                             selector=SELECTORS["anchored"](), slots=5, max_steps=100)
    chunks = h.chain(spec, [0, 15])
    return builder.build(chunks, chunks[-1].end_observation, [])


@pytest.mark.parametrize("api,name", WIRE_FORMATS)
@pytest.mark.parametrize("kind", INVALID)
def test_invalid_usage_keeps_the_act_and_is_counted_conservatively_in_every_wire_format(
        kind, api, name, srv, request_):
    figures = INVALID[kind]
    if api == "responses" or name.startswith("anthropic/"):
        figures = {RENAMED[k]: v for k, v in figures.items()}
    figure = next(iter(figures))  # the invalid one
    srv.script(fp.reported_usage(figures, usage=UNCACHED))
    reply = _model(srv, name, api_mode=api, max_attempts=1).propose(request_)
    assert reply.call is not None and json.loads(reply.call.arguments) == fp.DEFAULT_ARGUMENTS
    u = reply.usage
    assert _sane(u.cost_usd), u
    assert 0 <= u.cached_input_tokens <= u.input_tokens < 10**7 and 0 <= u.output_tokens < 10**7
    if figure in ("prompt_tokens", "input_tokens"):
        assert u.input_tokens >= request_.estimated_tokens  # counted as the request's own size at least
    else:
        assert u.output_tokens >= 60  # never less than a valid reply reports
    assert _says_invalid({"usage": u.to_json()}, figure), u  # the reply record's form


def test_a_negative_reported_cost_is_never_counted(srv, request_):
    """A provider's own ``usage.cost`` (OpenRouter style) for a model litellm cannot price."""
    srv.script(fp.reported_usage({"cost": -1799.99}))
    reply = _model(srv, "openai/any").propose(request_)
    assert reply.call is not None and reply.usage.cost_usd is None  # unknown, like any unpriced call
    assert _says_invalid({"usage": reply.usage.to_json()}, "cost")


def test_valid_usage_carries_no_note_and_litellms_price(srv, request_):
    reply = _model(srv).propose(request_)
    assert reply.usage.cost_usd == pytest.approx(476 * 2.5e-6 + 1024 * 1.25e-6 + 60 * 1e-5)  # gpt-4o list prices
    assert "note" not in reply.usage.to_json()


# ---- invalid usage against the episode cost limit --------------------------------------------------------


@pytest.fixture(scope="module")
def arm():
    from tests.support.toy_arm import ToyArm

    robot = ToyArm()
    yield robot
    robot.close()


@pytest.mark.parametrize("kind", INVALID)
def test_invalid_usage_still_stops_an_episode_at_its_cost_limit(kind, srv, arm, tmp_path):
    from tests.support.toy_arm import REACH_TASK

    srv.default = fp.reported_usage(INVALID[kind], HOLD, UNCACHED)
    recorder = EpisodeArtifacts(tmp_path, "ep", arm.spec, video=False)
    settings = EpisodeSettings(slots=5, step_limit=100, horizon=5, budget=Budget(max_cost_usd=0.01))
    result = run_episode(arm, REACH_TASK, 0, 0, _model(srv), SELECTORS["anchored"](), settings,
                         episode_id="ep", recorder=recorder)
    assert (result.ended_by, result.budget_limit) == ("budget", "budget.max_cost_usd")
    assert result.model_calls < 20  # the step limit alone would allow 20 calls
    assert result.executed_chunks == result.model_calls >= 1  # every act executed
    assert _sane(result.usage.cost_usd) and result.usage.cost_usd >= 0.01
    replies = _replies(tmp_path / "episodes" / "ep")
    figure = next(iter(INVALID[kind]))
    assert len(replies) == result.model_calls and all(_says_invalid(r, figure) for r in replies)


# ---- invalid usage against the run cost limit ------------------------------------------------------------


@pytest.fixture
def toy_suite(third_party, tmp_path, srv):
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)

    def make(*overrides: str):
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=[
                "embodiment=toy_arm", "layouts=3", "step_limit=20", "horizon=5", "video=false",
                "model=litellm", f"model.name={PRICED}", f"model.api_key={KEY}", f"model.api_base={srv.url}/v1",
                f"run_dir={tmp_path / 'run'}", f"demo_store={tmp_path / 'demos'}", *overrides,
            ])
        return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())

    return make


@pytest.mark.parametrize("kind", INVALID)
def test_invalid_usage_still_stops_a_run_at_its_cost_limit(kind, toy_suite, srv):
    srv.default = fp.reported_usage(INVALID[kind], HOLD, UNCACHED)
    settings = toy_suite("budget.run_max_cost_usd=0.01")
    with pytest.raises(RunBudgetReached) as info:
        run_suite(settings, progress=False)
    stop = info.value
    assert stop.left >= 1 and len(stop.rows) + stop.left == 3
    assert math.isfinite(stop.spent) and stop.spent >= 0.01
    run_dir = Path(settings.run_dir)
    rows = read_jsonl(run_dir / "results.jsonl")
    assert rows and all(_sane(r["cost_usd"]) and r["executed_chunks"] == r["model_calls"] for r in rows)
    figure = next(iter(INVALID[kind]))
    replies = [r for d in sorted((run_dir / "episodes").iterdir()) for r in _replies(d)]
    assert len(replies) == sum(r["model_calls"] for r in rows)
    assert all(_says_invalid(r, figure) for r in replies)


def test_recorded_costs_that_are_negative_or_not_numbers_never_lower_a_run_total():
    """Rows written before usage was screened (a resumed run) must not buy back budget."""
    rows = [{"cost_usd": 0.5}, {"cost_usd": -1799.99}, {"cost_usd": math.nan, "gate_cost_usd": -3.0},
            {"cost_usd": "lots"}, {"cost_usd": None, "gate_cost_usd": 0.25}]
    assert run_cost(rows) == 0.75
    assert run_cost([{"cost_usd": math.inf}]) == math.inf  # an infinite cost stops the run at once


def test_an_episode_cost_that_is_not_a_number_counts_as_the_limit_reached():
    from roboicl_core.types import Usage

    assert Budget(max_cost_usd=5.0).episode_limit(1, Usage(cost_usd=math.nan)) == "budget.max_cost_usd"
    assert Budget(max_cost_usd=5.0).episode_limit(1, Usage(cost_usd=4.0)) is None


# ---- a trickling provider against model.timeout_s ---------------------------------------------------------


@pytest.mark.parametrize("api,name", WIRE_FORMATS)
def test_a_trickling_reply_ends_the_attempt_within_twice_timeout_s(api, name, srv, request_):
    from roboicl_core.provider_kit import ProviderError

    srv.script(fp.trickle(0.2, 60.0))
    model = _model(srv, name, api_mode=api, timeout_s=3, max_attempts=1)
    t0 = time.perf_counter()
    with pytest.raises(ProviderError) as info:
        model.propose(request_)
    assert time.perf_counter() - t0 < 6.0  # the bound issue 28 states: 2x model.timeout_s
    assert info.value.kind == "timeout" and "model.timeout_s" in str(info.value)


def test_a_timed_out_attempt_is_retried_within_the_retry_bounds(srv, request_):
    srv.script(fp.trickle(0.2, 60.0))
    waits: list[float] = []
    reply = _model(srv, timeout_s=1, max_attempts=2, sleep=waits.append).propose(request_)
    assert reply.call is not None and len(srv.requests) == 2
    assert [f["kind"] for f in reply.raw["failed_attempts"]] == ["timeout"]
    assert reply.usage.failed_attempts == 1 and waits == [1.0]  # the ordinary back-off after one failure
