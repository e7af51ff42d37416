"""model=litellm against a real HTTP server on 127.0.0.1: what goes over the wire, what comes back,
how faults are retried, classified and reported. litellm is imported once per test session (~3 s)."""

from __future__ import annotations

import copy
import email.utils
import json
import time

import pytest

from roboicl_core import provider_kit as providers
from roboicl_core.grammar import ImagePart, UserMessage
from roboicl_core.memory import SELECTORS
from roboicl_core.provider_kit import (
    Fault,
    ProviderConfigError,
    ProviderError,
    RetryPolicy,
    call_with_retries,
    classify,
    normalise_usage,
    retry_after_seconds,
)
from roboicl_core.requests import RequestBuilder
from roboicl_core.types import Exchange, InvalidActionReceipt
from tests.support import fake_provider as fp
from tests.support import icl_helpers as h

KEY = "sk-test-not-a-real-key-123"

# litellm's own Ollama types trip a pydantic notice on first use; it is not ours to fix.
pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")


@pytest.fixture(scope="session")
def litellm():
    from roboicl_litellm.backend import load_litellm

    return load_litellm()


@pytest.fixture(scope="module")
def server():
    with fp.FakeProvider(lifetime_s=120) as provider:
        yield provider


@pytest.fixture
def srv(server):
    server.reset()
    yield server
    server.reset()


@pytest.fixture(scope="module")
def request_():
    """Two committed chunks and one rejected call in the tail: 3 images, 3 cache marks, tool history."""
    spec = h.bimanual_spec()
    builder = RequestBuilder(spec, h.toy_task(spec, 100), 15, train=None, runtime_calibration=h.calibration(),
                             selector=SELECTORS["anchored"](), slots=5, max_steps=100)
    chunks = h.chain(spec, [0, 15, 30])
    rejected = Exchange(h.act_call(spec, "call_bad", 15, "too big"),
                        InvalidActionReceipt(30, "row 3 exceeds 0.03 m").to_json())
    req = builder.build(chunks, chunks[-1].end_observation, [rejected])
    assert req.image_count == 3 and len(req.mark_indices) == 3
    return req


class Sleeps(list):
    def __call__(self, seconds: float) -> None:
        self.append(seconds)


@pytest.fixture
def model(litellm, srv):
    from roboicl_litellm.backend import LiteLLMModel

    made = []

    def make(name: str = "openai/any", **kw):
        base = srv.url if name.startswith("anthropic/") else srv.url + "/v1"
        kw.setdefault("api_base", base)
        kw.setdefault("api_key", KEY)
        kw.setdefault("sleep", Sleeps())
        m = LiteLLMModel(name, **kw)
        made.append(m)
        return m

    return make


def _images(req):
    return [p for m in req.messages if isinstance(m, UserMessage) for p in m.parts if isinstance(p, ImagePart)]


def _without_null_content(messages):
    return [{k: v for k, v in m.items() if not (k == "content" and v is None)} for m in messages]


# ---- what arrives on the wire --------------------------------------------------------------------


def test_chat_completions_wire_and_parsed_reply(model, srv, request_):
    reply = model().propose(request_)
    (got,) = srv.requests
    assert got.path == "/v1/chat/completions"
    assert got.headers["authorization"] == f"Bearer {KEY}"
    body = got.body
    want = providers.to_chat_completions(request_, "openai/any")
    # litellm sends our rendering unchanged (it only drops the null content of assistant turns).
    assert _without_null_content(body["messages"]) == _without_null_content(want["messages"])
    # Strict tools carry the schema within OpenAI's strict subset (maxLength stated in the description).
    assert body["tools"] == want["tools"]
    assert body["tools"][0]["function"]["parameters"] == providers.strict_schema(request_.tool["parameters"])
    assert body["tool_choice"] == {"type": "function", "function": {"name": "act"}}
    assert body["parallel_tool_calls"] is False
    assert body["prompt_cache_key"] == "roboicl-" + request_.stable_prefix_hash[:32]
    urls = [p["image_url"]["url"] for m in body["messages"] if isinstance(m.get("content"), list)
            for p in m["content"] if p["type"] == "image_url"]
    assert urls == [providers.data_url(p) for p in _images(request_)]
    assert all(u.startswith("data:image/jpeg;base64,/9j/") for u in urls)
    assert "cache_control" not in json.dumps(body)
    assert [m["role"] for m in body["messages"]].count("tool") == 3  # two receipts + the rejection

    assert reply.error is None
    assert reply.call.call_id.startswith("call_")
    assert json.loads(reply.call.arguments) == fp.DEFAULT_ARGUMENTS
    u = reply.usage
    assert (u.input_tokens, u.cached_input_tokens, u.output_tokens, u.reasoning_tokens) == (1500, 1024, 60, 12)
    assert (u.calls, u.failed_attempts, u.cost_usd) == (1, 0, None)  # unknown model: no price
    assert u.latency_s > 0
    text = json.dumps(reply.raw)  # JSON-able, and the key never enters it
    assert KEY not in text and reply.raw["response"]["choices"][0]["message"]["tool_calls"]


def test_chat_options_reach_the_wire(model, srv, request_):
    model(max_output_tokens=321, temperature=0.2, reasoning_effort="low").propose(request_)
    body = srv.requests[-1].body
    assert (body["max_tokens"], body["temperature"], body["reasoning_effort"]) == (321, 0.2, "low")


def test_anthropic_gets_cache_control_on_marked_blocks(model, srv, request_):
    srv.script(fp.tool_call(usage=fp.Usage(input_tokens=1500, cached_tokens=1000, cache_write_tokens=200)))
    reply = model("anthropic/claude-sonnet-4-5").propose(request_)
    got = srv.requests[-1]
    assert got.path == "/v1/messages"
    assert got.headers["x-api-key"] == KEY and got.headers["anthropic-version"]
    body = got.body
    # litellm's translation of our chat payload is exactly our native Anthropic rendering.
    native = providers.to_anthropic(request_, "claude-sonnet-4-5")
    assert body["messages"] == native["messages"]
    marked = [b["text"] for t in body["messages"] for b in t["content"] if "cache_control" in b]
    assert len(marked) == len(request_.mark_indices) == 3
    assert all(b["cache_control"] == {"type": "ephemeral"}
               for t in body["messages"] for b in t["content"] if "cache_control" in b)
    assert marked[-1] == '<OBSERVATION_END step="30"/>'
    imgs = [b for t in body["messages"] for b in t["content"] if b["type"] == "image"]
    assert len(imgs) == 3 and imgs[0]["source"]["type"] == "base64"
    assert imgs[0]["source"]["media_type"] == "image/jpeg"
    assert body["tool_choice"]["type"] == "tool" and body["tool_choice"]["name"] == "act"
    assert body["tools"][0]["input_schema"] == providers.strict_schema(request_.tool["parameters"])
    assert "prompt_cache_key" not in body  # Anthropic rejects it

    assert reply.call.call_id.startswith("toolu_")
    assert json.loads(reply.call.arguments) == fp.DEFAULT_ARGUMENTS
    u = reply.usage
    # Anthropic's disjoint counts become whole input / cached part / cache writes.
    assert (u.input_tokens, u.cached_input_tokens, u.cache_write_tokens) == (1500, 1000, 200)
    assert u.cost_usd is not None and u.cost_usd > 0  # litellm knows Claude's price
    assert reply.usage.cache_hit_rate == pytest.approx(1000 / 1500)


def test_anthropic_thinking_relaxes_the_forced_tool(model, srv, request_):
    model("anthropic/claude-sonnet-4-5", reasoning_effort="high", max_output_tokens=8000).propose(request_)
    body = srv.requests[-1].body
    assert body["thinking"]["type"] == "enabled"
    assert body["tool_choice"]["type"] == "auto"


def _strictly_valid(adapter, value) -> None:
    """TypedDict validation drops unknown keys, so equality after validation also rules them out."""
    assert adapter.validate_python(copy.deepcopy(value)) == value


def test_responses_payload_matches_the_openai_types(model, srv, request_):
    import typing

    from openai.types.responses import ResponseInputParam, ToolParam, response_create_params
    from pydantic import TypeAdapter

    srv.script(fp.tool_call(reasoning=True))
    reply = model(api_mode="responses", reasoning_effort="high", max_output_tokens=900).propose(request_)
    got = srv.requests[-1]
    assert got.path == "/v1/responses"
    body = got.body
    allowed = set(typing.get_type_hints(response_create_params.ResponseCreateParamsBase))
    assert set(body) <= allowed, set(body) - allowed
    _strictly_valid(TypeAdapter(ResponseInputParam), body["input"])
    # ``tools`` is an Iterable in the TypedDict (pydantic keeps it lazy), so it is checked as a list.
    _strictly_valid(TypeAdapter(list[ToolParam]), body["tools"])
    _strictly_valid(TypeAdapter(response_create_params.ResponseCreateParamsNonStreaming),
                    {k: v for k, v in body.items() if k != "tools"})
    assert body["input"] == providers.to_responses(request_, "openai/any")["input"]
    assert body["tool_choice"] == {"type": "function", "name": "act"}
    assert body["tools"][0]["name"] == "act" and body["tools"][0]["strict"] is True
    assert body["store"] is False and body["parallel_tool_calls"] is False
    assert body["prompt_cache_key"] == "roboicl-" + request_.stable_prefix_hash[:32]
    assert body["reasoning"]["effort"] == "high" and body["max_output_tokens"] == 900
    assert body["include"] == ["reasoning.encrypted_content"]
    images = [c for item in body["input"] if item.get("role") == "user" for c in item["content"]
              if c["type"] == "input_image"]
    assert [c["image_url"] for c in images] == [providers.data_url(p) for p in _images(request_)]

    assert reply.error is None and reply.call.call_id.startswith("call_")
    assert reply.call.reasoning and reply.call.reasoning[0]["type"] == "reasoning"
    assert reply.call.reasoning[0]["encrypted_content"] == "gAAAAB-opaque"
    u = reply.usage
    assert (u.input_tokens, u.cached_input_tokens, u.output_tokens, u.reasoning_tokens) == (1500, 1024, 60, 12)


# ---- replies that are not one usable act call -----------------------------------------------------


@pytest.mark.parametrize("api_mode", ["chat", "responses"])
@pytest.mark.parametrize("action,needle", [
    (fp.text_only("I would move the left arm first."), "no act tool call (it held text only: \"I would move"),
    (fp.tool_calls(fp.DEFAULT_ARGUMENTS, fp.DEFAULT_ARGUMENTS), "held 2 tool calls"),
    (fp.tool_call('{"actions": [[0.0, 0.1'), "not valid JSON"),
    (fp.tool_call("[1, 2]"), "not an object"),
    (fp.tool_call(name="move"), "named 'move'"),
])
def test_unusable_replies_become_model_readable_errors(model, srv, request_, api_mode, action, needle):
    srv.script(action)
    reply = model(api_mode=api_mode).propose(request_)
    assert reply.call is None
    assert needle in reply.error
    assert reply.usage.calls == 1 and reply.usage.input_tokens == 1500  # the call still cost tokens
    assert len(srv.requests) == 1  # a bad answer is the model's; it is not retried


def test_anthropic_text_reply_is_an_error_not_a_crash(model, srv, request_):
    srv.script(fp.text_only("no tool for me"))
    reply = model("anthropic/claude-sonnet-4-5").propose(request_)
    assert reply.call is None and "no act tool call" in reply.error and "no tool for me" in reply.error


# ---- transport faults -------------------------------------------------------------------------------


def test_429_waits_retry_after_then_succeeds(model, srv, request_):
    srv.script(fp.status(429, "rate_limit_exceeded", headers={"Retry-After": "7"}))
    m = model()
    reply = m.propose(request_)
    assert reply.call is not None and len(srv.requests) == 2
    assert m.sleep == [7.0]
    assert reply.usage.failed_attempts == 1 and reply.usage.calls == 1
    assert reply.raw["failed_attempts"][0]["kind"] == "rate_limit"
    assert reply.raw["failed_attempts"][0]["retry_after_s"] == 7.0


def test_retry_after_is_capped_at_60_s(model, srv, request_):
    srv.script(fp.status(429, "rate_limit_exceeded", headers={"Retry-After": "3600"}))
    m = model()
    m.propose(request_)
    assert m.sleep == [60.0]


def test_retry_after_date_and_ms_headers():
    future = email.utils.formatdate(time.time() + 30, usegmt=True)
    assert 25 <= retry_after_seconds({"Retry-After": future}) <= 31
    assert retry_after_seconds({"retry-after-ms": "1500", "retry-after": "9"}) == 1.5
    assert retry_after_seconds({"Retry-After": "soon"}) is None and retry_after_seconds(None) is None


def test_backoff_without_retry_after_is_1_2_4_8_capped():
    p = RetryPolicy(max_attempts=6)
    f = Fault("server", True)
    assert [p.delay(n, f) for n in range(1, 6)] == [1.0, 2.0, 4.0, 8.0, 8.0]


@pytest.mark.parametrize("fault,kind", [
    (fp.status(500), "server"),
    (fp.status(503, "overloaded_error"), "server"),
    (fp.reset(), "connection"),
    (fp.truncated(), "bad_response"),
])
def test_transient_faults_are_retried_with_backoff(model, srv, request_, fault, kind):
    srv.script(fault, fault)
    m = model()
    reply = m.propose(request_)
    assert reply.call is not None and len(srv.requests) == 3
    assert m.sleep == [1.0, 2.0]
    assert reply.usage.failed_attempts == 2
    assert [f["kind"] for f in reply.raw["failed_attempts"]] == [kind, kind]


def test_timeout_is_retried(model, srv, request_):
    srv.script(fp.stall(1.0))
    m = model(timeout_s=0.25)
    t0 = time.perf_counter()
    reply = m.propose(request_)
    assert reply.call is not None and m.sleep == [1.0]
    assert reply.raw["failed_attempts"][0]["kind"] == "timeout"
    assert time.perf_counter() - t0 < 0.9  # the stalled attempt was abandoned at the timeout


def test_exhausted_retries_raise_provider_error(model, srv, request_):
    srv.script(fp.status(500), fp.status(502), fp.status(500, message="still down"))
    m = model(max_attempts=3)
    with pytest.raises(ProviderError, match="failed 3 time") as info:
        m.propose(request_)
    err = info.value
    assert (err.kind, err.retryable, err.attempts, err.status) == ("server", True, 3, 500)
    assert "rerun the same command to resume" in str(err) and "still down" in str(err)
    assert err.usage.failed_attempts == 3 and err.usage.calls == 0
    assert m.sleep == [1.0, 2.0] and len(srv.requests) == 3


@pytest.mark.parametrize("action,kind", [
    (fp.status(400, "invalid_request_error", "bad image"), "bad_request"),
    (fp.status(429, "insufficient_quota", "You exceeded your current quota", error_code="insufficient_quota"),
     "quota"),
    (fp.status(401, "invalid_api_key", "Incorrect API key provided"), "auth"),
    (fp.status(400, "invalid_request_error", "flagged", error_code="content_policy_violation"),
     "content_policy"),
    (fp.status(400, "invalid_request_error", "maximum context length is 128000 tokens",
               error_code="context_length_exceeded"), "context_window"),
    (fp.status(404, "not_found_error", "model not found"), "not_found"),
])
def test_deterministic_failures_are_not_retried(model, srv, request_, action, kind):
    srv.script(action)
    m = model()
    with pytest.raises(ProviderError, match="Not retried") as info:
        m.propose(request_)
    assert info.value.kind == kind and not info.value.retryable and info.value.attempts == 1
    assert len(srv.requests) == 1 and m.sleep == []
    assert KEY not in str(info.value)


def test_anthropic_rate_limit_is_retried(model, srv, request_):
    srv.script(fp.status(429, "rate_limit_error", headers={"retry-after": "3"}))
    m = model("anthropic/claude-sonnet-4-5")
    assert m.propose(request_).call is not None
    assert m.sleep == [3.0] and len(srv.requests) == 2


def test_bugs_are_not_mistaken_for_provider_faults():
    def broken():
        raise TypeError("a bug in our code")

    with pytest.raises(TypeError):
        call_with_retries(broken, RetryPolicy(), sleep=lambda s: None)
    assert classify(KeyError("x")) is None
    assert classify(ConnectionResetError()).kind == "connection"
    assert classify(TimeoutError()).kind == "timeout"


# ---- keys and configuration --------------------------------------------------------------------------


def test_missing_provider_key_fails_at_construction(litellm, monkeypatch):
    from roboicl_litellm.backend import LiteLLMModel

    for var in ("OPENAI_API_KEY", "ANTHROPIC_API_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(ProviderConfigError, match="OPENAI_API_KEY"):
        LiteLLMModel("openai/gpt-4.1-mini")
    with pytest.raises(ProviderConfigError, match="ANTHROPIC_API_KEY"):
        LiteLLMModel("anthropic/claude-sonnet-4-5")
    with pytest.raises(ProviderConfigError, match="GEMINI_API_KEY"):
        LiteLLMModel("gemini/gemini-2.5-pro")
    monkeypatch.setenv("ANTHROPIC_API_KEY", "sk-ant-from-env")
    assert LiteLLMModel("anthropic/claude-sonnet-4-5").api_key is None  # litellm reads the variable
    # Local servers need no key.
    LiteLLMModel("ollama_chat/llava")
    LiteLLMModel("hosted_vllm/Qwen2.5-VL-7B", api_base="http://127.0.0.1:8000/v1")


def test_api_key_env_override(litellm, monkeypatch, srv, request_):
    from roboicl_litellm.backend import LiteLLMModel

    monkeypatch.delenv("ROBOICL_TEST_KEY", raising=False)
    with pytest.raises(ProviderConfigError, match=r"\$ROBOICL_TEST_KEY is not set"):
        LiteLLMModel("openai/any", api_key_env="ROBOICL_TEST_KEY")
    monkeypatch.setenv("ROBOICL_TEST_KEY", "sk-from-custom-var")
    m = LiteLLMModel("openai/any", api_base=srv.url + "/v1", api_key_env="ROBOICL_TEST_KEY")
    m.propose(request_)
    assert srv.requests[-1].headers["authorization"] == "Bearer sk-from-custom-var"


@pytest.mark.parametrize("kw,needle", [
    ({"api_mode": "completions"}, "api_mode"),
    ({"reasoning_effort": "huge"}, "reasoning_effort"),
    ({"max_output_tokens": 0}, "max_output_tokens"),
    ({"max_attempts": 0}, "max_attempts"),
    ({"timeout_s": 0}, "timeout_s"),
])
def test_bad_options_fail_with_the_knob(litellm, kw, needle):
    from roboicl_litellm.backend import LiteLLMModel

    with pytest.raises(ProviderConfigError, match=needle):
        LiteLLMModel("openai/any", api_key="x", **kw)


def test_an_unknown_option_is_refused_by_the_registered_factory(litellm):
    from roboicl_core import plugins

    with pytest.raises(ValueError, match="temprature"):
        plugins.registry().get("model", "litellm")(name="openai/any", api_key="x", temprature=0.1)


def test_model_string_is_required(litellm):
    from roboicl_litellm.backend import LiteLLMModel

    with pytest.raises(ProviderConfigError, match="model.name"):
        LiteLLMModel("litellm", backend="litellm")
    assert LiteLLMModel(backend="litellm", name="openai/x", api_key="k").model_name == "openai/x"


def test_plugin_registers_litellm_lazily():
    import subprocess
    import sys

    code = ("import sys, types; import roboicl_litellm.plugin as p; got = {}; "
            "p.roboicl_register(types.SimpleNamespace(model=lambda n, f: got.update({n: f}))); "
            "print(sorted(got), 'litellm' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["['litellm']", "False"], out.stderr


# ---- usage normalisation (pure) -------------------------------------------------------------------------


def test_usage_shapes_normalise_to_whole_input():
    chat = normalise_usage({"prompt_tokens": 900, "completion_tokens": 40,
                            "prompt_tokens_details": {"cached_tokens": 512},
                            "completion_tokens_details": {"reasoning_tokens": 30}})
    resp = normalise_usage({"input_tokens": 900, "output_tokens": 40, "input_tokens_details": {"cached_tokens": 512},
                            "output_tokens_details": {"reasoning_tokens": 30}})
    native = normalise_usage({"input_tokens": 188, "cache_read_input_tokens": 512,
                              "cache_creation_input_tokens": 200, "output_tokens": 40})
    for u in (chat, resp):
        assert (u.input_tokens, u.cached_input_tokens, u.output_tokens, u.reasoning_tokens) == (900, 512, 40, 30)
    assert (native.input_tokens, native.cached_input_tokens, native.cache_write_tokens) == (900, 512, 200)
    empty = normalise_usage(None)
    assert (empty.input_tokens, empty.calls, empty.cache_hit_rate) == (0, 1, None)


# ---- a recorded litellm reply replays ----------------------------------------------------------------


def test_recorded_reply_replays_offline(model, srv, request_, tmp_path):
    from roboicl_core.artifacts import EpisodeArtifacts
    from roboicl_core.contracts import EpisodeInfo
    from roboicl_models.replay import ReplayModel

    spec = h.bimanual_spec()
    live = model("anthropic/claude-sonnet-4-5").propose(request_)
    art = EpisodeArtifacts(tmp_path, "ep", spec, video=False)
    art.request(0, request_)
    art.reply(0, live)
    art.close()
    assert KEY not in (tmp_path / "episodes" / "ep" / "replies" / "0000.json").read_text()
    replay = ReplayModel(run_dir=str(tmp_path))
    replay.start_episode(EpisodeInfo(h.toy_task(spec, 100), spec, 15, 0, 0, "ep"))
    again = replay.propose(request_)
    assert again.call.call_id == live.call.call_id and again.call.arguments == live.call.arguments
    assert again.usage.to_json() == live.usage.to_json()
    assert len(srv.requests) == 1  # replay never touches the network


# ---- in the episode loop --------------------------------------------------------------------------------


def test_episode_loop_turns_a_text_reply_into_a_notice_the_model_sees(model, srv):
    import numpy as np

    from roboicl_core.episode import EpisodeSettings, run_episode
    from tests.support.toy_arm import REACH_TASK, ToyArm

    rows = np.zeros((5, 7))
    rows[:, 6] = 1.0
    hold = {"actions": rows.tolist(), "execution_note": "hold still"}
    srv.script(fp.text_only("Let me think about the ball."), fp.status(503), fp.tool_call(hold),
               fp.tool_call(hold))
    arm = ToyArm()
    try:
        m = model()
        result = run_episode(arm, REACH_TASK, 0, 0, m, SELECTORS["anchored"](),
                             EpisodeSettings(slots=5, step_limit=10, horizon=5), episode_id="ep")
    finally:
        arm.close()
    assert (result.model_calls, result.executed_chunks, result.rejected_calls) == (3, 2, 1)
    assert result.steps == 10 and len(srv.requests) == 4 and m.sleep == [1.0]
    assert result.usage.calls == 3 and result.usage.failed_attempts == 1
    assert result.usage.input_tokens == 3 * 1500
    # The second request (after the retried 503) carries the notice; usage never reaches the model.
    second = json.dumps(srv.requests[1].body)
    assert "no_valid_act_call" in second and "Let me think about the ball." in second
    assert "cached_input_tokens" not in json.dumps(srv.requests[-1].body)


def test_local_servers_need_no_key_and_get_only_supported_params(model, srv, request_, monkeypatch):
    from roboicl_litellm.backend import LiteLLMModel

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("HOSTED_VLLM_API_KEY", raising=False)
    vllm = LiteLLMModel("hosted_vllm/Qwen2.5-VL-7B", api_base=srv.url + "/v1", sleep=Sleeps())
    assert vllm.propose(request_).call is not None
    got = srv.requests[-1]
    assert got.path == "/v1/chat/completions" and got.body["model"] == "Qwen2.5-VL-7B"
    assert got.body["tool_choice"] == {"type": "function", "function": {"name": "act"}}
    ollama = LiteLLMModel("ollama_chat/llava")
    assert "parallel_tool_calls" not in ollama.payload(request_)  # litellm cannot map it for Ollama
    with pytest.raises(ProviderConfigError, match="ollama_chat/llava"):
        LiteLLMModel("ollama/llava")  # the completion endpoint takes no tools


@pytest.mark.parametrize("arguments", [
    '{"actions": [[' + "9" * 5000 + ']], "execution_note": "x"}',  # past Python's 4,300-digit int limit
    '{"actions": ' + "[" * 5000 + "]" * 5000 + ', "execution_note": "x"}',  # nested past the recursion limit
], ids=["5000-digit number", "nested 5000 deep"])
def test_act_arguments_litellm_cannot_decode_go_back_to_the_model_and_are_not_resent(model, srv, request_,
                                                                                     arguments):
    srv.script(fp.tool_call(arguments))
    reply = model(max_attempts=3).propose(request_)
    assert reply.call is None and "could not be decoded" in reply.error and "flat list" in reply.error
    assert len(srv.requests) == 1  # the model's fault, billed once, never retried as a server error
