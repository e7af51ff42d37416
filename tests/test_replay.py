"""model=replay: recorded replies come back call by call, guarded by the stable prefix hash."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from roboicl_core.artifacts import EpisodeArtifacts
from roboicl_core.contracts import EpisodeInfo
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import RequestBuilder
from roboicl_core.types import ModelReply, Usage
from roboicl_models.replay import ReplayConfigError, ReplayError, ReplayModel, roboicl_register
from tests.support import icl_helpers as h

KEY = "put_bottles-L0-K0-S0"


def builder(spec, instruction: str | None = None):
    task = h.toy_task(spec, 100)
    if instruction is not None:
        from dataclasses import replace

        task = replace(task, instruction=instruction)
    return RequestBuilder(spec, task, 15, train=None, runtime_calibration=h.calibration(),
                          selector=SELECTORS["anchored"](), slots=5, max_steps=100)


def requests(b, spec):
    chunks = h.chain(spec, [0, 15, 30])
    return [b.build(chunks[:i], (chunks[i - 1].end_observation if i else chunks[0].start_observation))
            for i in range(3)]


def info(spec, key=KEY):
    return EpisodeInfo(h.toy_task(spec, 100), spec, 15, 0, 0, key)


@pytest.fixture
def recorded(tmp_path):
    """A run directory with three calls of one episode: two act calls and one error reply."""
    spec = h.bimanual_spec()
    reqs = requests(builder(spec), spec)
    art = EpisodeArtifacts(tmp_path, KEY, spec, video=False)
    replies = [
        ModelReply(h.act_call(spec, "call_a", 15, "first"),
                   Usage(input_tokens=1500, cached_input_tokens=1024, output_tokens=60, latency_s=0.5,
                         cost_usd=0.01, calls=1), raw={"provider": "x"}),
        ModelReply(None, Usage(input_tokens=1600, calls=1, failed_attempts=1),
                   error="the reply held no act tool call"),
        ModelReply(h.act_call(spec, "call_c", 15, "third"), Usage(input_tokens=1700, calls=1)),
    ]
    for i, (req, rep) in enumerate(zip(reqs, replies)):
        art.request(i, req)
        art.reply(i, rep)
    art.close()
    return tmp_path, spec, reqs, replies


def test_replays_calls_in_order_with_their_usage(recorded):
    run_dir, spec, reqs, replies = recorded
    m = ReplayModel(run_dir=str(run_dir))
    m.start_episode(info(spec))
    got = [m.propose(r) for r in reqs]
    assert got[0].call.call_id == "call_a" and got[0].call.arguments == replies[0].call.arguments
    assert got[0].usage.to_json() == replies[0].usage.to_json()
    assert got[1].call is None and got[1].error == "the reply held no act tool call"
    assert got[1].usage.failed_attempts == 1
    assert got[2].call.call_id == "call_c"
    assert got[0].raw["raw"] == {"provider": "x"} and got[0].raw["replay_of"].endswith("replies/0000.json")
    assert got[2].raw["recorded_step"] == got[2].raw["step"] == 30
    json.dumps([g.raw for g in got])


def test_a_new_episode_starts_from_call_zero(recorded):
    run_dir, spec, reqs, _ = recorded
    m = ReplayModel(run_dir=str(run_dir))
    m.start_episode(info(spec))
    m.propose(reqs[0])
    m.start_episode(info(spec))
    assert m.propose(reqs[0]).call.call_id == "call_a"


def test_running_past_the_recording_is_a_clear_error(recorded):
    run_dir, spec, reqs, _ = recorded
    m = ReplayModel(run_dir=str(run_dir))
    m.start_episode(info(spec))
    for r in reqs:
        m.propose(r)
    with pytest.raises(ReplayError, match="asks for call 3 but the recording holds 3 replies"):
        m.propose(reqs[-1])


def test_changed_prefix_is_refused_unless_not_strict(recorded):
    run_dir, spec, _, _ = recorded
    other = requests(builder(spec, instruction="Put the cans into the dustbin."), spec)
    m = ReplayModel(run_dir=str(run_dir))
    m.start_episode(info(spec))
    with pytest.raises(ReplayError, match="stable prefix hash .* differs from the recorded"):
        m.propose(other[0])
    loose = ReplayModel(run_dir=str(run_dir), strict_prefix=False)
    loose.start_episode(info(spec))
    assert loose.propose(other[0]).call.call_id == "call_a"


def test_unknown_episode_lists_recorded_ones(recorded):
    run_dir, spec, _, _ = recorded
    m = ReplayModel(run_dir=str(run_dir))
    with pytest.raises(ReplayError, match=f"no recording of episode 'other-L1'.*{KEY}"):
        m.start_episode(info(spec, key="other-L1"))


def test_missing_request_record_needs_strict_off(recorded):
    run_dir, spec, reqs, _ = recorded
    (run_dir / "episodes" / KEY / "requests" / "0000.json").unlink()
    m = ReplayModel(run_dir=str(run_dir))
    m.start_episode(info(spec))
    with pytest.raises(ReplayError, match="strict_prefix=false"):
        m.propose(reqs[0])
    loose = ReplayModel(run_dir=str(run_dir), strict_prefix=False)
    loose.start_episode(info(spec))
    assert loose.propose(reqs[0]).call.call_id == "call_a"


@pytest.mark.parametrize("kw,needle", [
    ({}, "model.run_dir"),
    ({"run_dir": "/nonexistent/run"}, "holds no episodes/"),
])
def test_bad_config_fails_at_construction(kw, needle):
    with pytest.raises(ReplayConfigError, match=needle):
        ReplayModel(**kw)


def test_an_unknown_option_is_refused_by_the_registered_factory():
    from roboicl_core import plugins

    with pytest.raises(ValueError, match="model=replay takes no option strict"):
        plugins.registry().get("model", "replay")(run_dir=".", strict=True)


def test_replay_registers_under_its_name():
    got = {}
    roboicl_register(SimpleNamespace(model=lambda name, factory: got.update({name: factory})))
    assert got == {"replay": ReplayModel}


def test_configs_compose():
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module("roboicl_conf", version_base="1.3"):
        replay = compose("config", overrides=["run_dir=/tmp/x", "model=replay", "model.run_dir=/tmp/run"])
        lite = compose("config", overrides=["run_dir=/tmp/x", "model=litellm",
                                            "model.name=anthropic/claude-sonnet-4-5"])
    assert OmegaConf.to_container(replay.model) == {"name": "replay", "run_dir": "/tmp/run", "strict_prefix": True}
    node = OmegaConf.to_container(lite.model)
    assert node["backend"] == "litellm" and node["name"] == "anthropic/claude-sonnet-4-5"
    assert node["api_mode"] == "chat" and node["max_attempts"] == 3
