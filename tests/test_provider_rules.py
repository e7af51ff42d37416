"""Requests each provider accepts under its own documented rules, with reasoning on and off.

``tests.support.provider_rules.RuleServer`` applies OpenAI Chat Completions', OpenAI Responses',
Anthropic Messages' and Gemini's request rules (each citing its document) and answers a violation as
the provider does. Two kinds of tests:

* one per rule: a hand-made body that breaks it is refused under that rule's id, and the body it
  was made from is accepted (so the rule cannot pass by never firing);
* episodes through litellm (real litellm calls, ``api_base`` at the rule server): the toy arm for
  the provider x path x K x reasoning matrix, and (slow) the Franka lift of the main job and a
  bimanual task. Every run must draw 0 violations and, for the reasoning runs, 5+ calls: before this
  change Claude with reasoning was refused from the first call at K>=1 (the TRAIN act call has no
  thinking) and from the second at K=0 on Chat (thinking dropped), from the first on Responses (tool
  forced with thinking), and OpenAI refused every strict tool (``maxLength`` outside the strict subset).
"""

from __future__ import annotations

import base64
import copy
import io
import json
import re
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from roboicl_core import provider_kit as providers
from roboicl_core.demos import build_train_bundle
from roboicl_core.episode import EpisodeSettings, run_episode
from roboicl_core.memory import SELECTORS
from tests.support import provider_rules as pr

KEY = "sk-provider-rules-not-a-real-key-29"

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning",
                                        "ignore:.*PydanticSerializationUnexpectedValue.*:UserWarning",
                                        "ignore:Pydantic serializer warnings:UserWarning")


def jpeg(width: int = 8, height: int = 6) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.new("RGB", (width, height), (120, 30, 30)).save(out, format="JPEG")
    return out.getvalue()


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


SCHEMA = {
    "type": "object", "additionalProperties": False,
    "properties": {
        "actions": {"type": "array", "minItems": 2, "maxItems": 2,
                    "items": {"type": "array", "minItems": 7, "maxItems": 7, "items": {"type": "number"}}},
        "execution_note": {"type": "string", "description": "At most 400 characters"},
    },
    "required": ["actions", "execution_note"],
}
ARGS = {"actions": [[0.0] * 7] * 2, "execution_note": "hold"}


# ---- hand-made bodies: a good one per wire format, and the ways to break each rule ------------------


def chat_body(ledger: pr.Ledger) -> dict:
    return {
        "model": "gpt-5",
        "messages": [
            {"role": "system", "content": "instructions"},
            {"role": "user", "content": [{"type": "text", "text": "observation"},
                                         {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64," + b64(jpeg()),
                                                                             "detail": "original"}}]},
            {"role": "assistant", "content": None,
             "tool_calls": [{"id": "call_1", "type": "function", "function": {"name": "act", "arguments": json.dumps(ARGS)}}]},
            {"role": "tool", "tool_call_id": "call_1", "content": "receipt"},
            {"role": "user", "content": [{"type": "text", "text": "next observation"}]},
        ],
        "tools": [{"type": "function", "function": {"name": "act", "description": "d", "parameters": copy.deepcopy(SCHEMA),
                                                    "strict": True}}],
        "tool_choice": {"type": "function", "function": {"name": "act"}},
        "parallel_tool_calls": False,
    }


def responses_body(ledger: pr.Ledger) -> dict:
    encrypted = "enc_issued"
    ledger.reasoning[encrypted] = "call_1"
    return {
        "model": "gpt-5", "instructions": "instructions", "store": False,
        "input": [
            {"role": "user", "content": [{"type": "input_text", "text": "observation"},
                                         {"type": "input_image", "image_url": "data:image/jpeg;base64," + b64(jpeg()),
                                          "detail": "original"}]},
            {"type": "reasoning", "id": "rs_1", "summary": [], "encrypted_content": encrypted},
            {"type": "function_call", "call_id": "call_1", "name": "act", "arguments": json.dumps(ARGS)},
            {"type": "function_call_output", "call_id": "call_1", "output": "receipt"},
            {"role": "user", "content": [{"type": "input_text", "text": "next observation"}]},
        ],
        "tools": [{"type": "function", "name": "act", "description": "d", "parameters": copy.deepcopy(SCHEMA),
                   "strict": True}],
        "tool_choice": {"type": "function", "name": "act"}, "parallel_tool_calls": False,
        "reasoning": {"effort": "low"}, "include": ["reasoning.encrypted_content"],
    }


def anthropic_body(ledger: pr.Ledger) -> dict:
    signature = ledger.sign("thinking", "plan", "toolu_1")
    ledger.thinking[signature] = ("plan", "toolu_1")
    image = {"type": "image", "source": {"type": "base64", "media_type": "image/jpeg", "data": b64(jpeg())}}
    return {
        "model": "claude-sonnet-4-5", "max_tokens": 8192, "thinking": {"type": "enabled", "budget_tokens": 4096},
        "system": [{"type": "text", "text": "instructions"}],
        "tools": [{"name": "act", "description": "d", "input_schema": copy.deepcopy(SCHEMA)}],
        "tool_choice": {"type": "auto", "disable_parallel_tool_use": True},
        "messages": [
            {"role": "user", "content": [{"type": "text", "text": "observation"}, image,
                                         {"type": "text", "text": "end", "cache_control": {"type": "ephemeral"}}]},
            {"role": "assistant", "content": [{"type": "thinking", "thinking": "plan", "signature": signature},
                                              {"type": "tool_use", "id": "toolu_1", "name": "act", "input": ARGS}]},
            {"role": "user", "content": [{"type": "tool_result", "tool_use_id": "toolu_1", "content": "receipt"},
                                         {"type": "text", "text": "next observation"}]},
        ],
    }


def gemini_body(ledger: pr.Ledger) -> dict:
    signature = ledger.sign("thought", pr.canonical_call("act", ARGS))
    ledger.thought[signature] = pr.canonical_call("act", ARGS)
    return {
        "model": "gemini-3-pro-preview",
        "contents": [
            {"role": "user", "parts": [{"text": "observation"},
                                       {"inline_data": {"mime_type": "image/jpeg", "data": b64(jpeg())}}]},
            {"role": "model", "parts": [{"function_call": {"name": "act", "args": ARGS}, "thoughtSignature": signature}]},
            {"role": "user", "parts": [{"function_response": {"name": "act", "response": {"content": "receipt"}}}]},
            {"role": "user", "parts": [{"text": "next observation"}]},
        ],
        "tools": [{"function_declarations": [{"name": "act", "parameters": copy.deepcopy(SCHEMA)}]}],
        "generationConfig": {"thinkingConfig": {"thinkingLevel": "low", "includeThoughts": True}},
    }


GOOD = {"openai_chat": chat_body, "openai_responses": responses_body, "anthropic": anthropic_body,
        "gemini": gemini_body}


def _strict_max_length(body, tools_key):
    tool = body["tools"][0]
    params = tool["function"]["parameters"] if tools_key == "function" else tool["parameters"]
    params["properties"]["execution_note"] = {"type": "string", "maxLength": 400}


def _chat_drop_tool_message(b):
    del b["messages"][3]


def _chat_thinking_blocks(b):
    b["messages"][2]["thinking_blocks"] = [{"type": "thinking", "thinking": "plan", "signature": "s"}]


def _chat_cache_control(b):
    b["messages"][1]["content"][0]["cache_control"] = {"type": "ephemeral"}


def _chat_many_images(b):
    part = b["messages"][1]["content"][1]
    b["messages"][1]["content"] = [part] * (pr.OPENAI_MAX_IMAGES + 1)


def _responses_drop_output(b):
    del b["input"][3]


def _responses_output_without_call(b):
    b["input"][3]["call_id"] = "call_unknown"


def _responses_reasoning_unknown(b):
    b["input"][1]["encrypted_content"] = "enc_made_up"


def _responses_reasoning_without_following(b):
    b["input"].insert(4, {"type": "reasoning", "id": "rs_2", "summary": [], "encrypted_content": "enc_issued"})


def _responses_cache_control(b):
    b["input"][0]["content"][0]["cache_control"] = {"type": "ephemeral"}


def _responses_breakpoint_on_old_model(b):
    b["input"][0]["content"][0]["prompt_cache_breakpoint"] = {"mode": "explicit"}


def _responses_many_images(b):
    part = b["input"][0]["content"][1]
    b["input"][0]["content"] = [part] * (pr.OPENAI_MAX_IMAGES + 1)


def _anthropic_first_assistant(b):
    b["messages"].insert(0, {"role": "assistant", "content": [{"type": "text", "text": "hello"}]})


def _anthropic_system_role(b):
    b["messages"].insert(1, {"role": "system", "content": "more instructions"})


def _anthropic_text_before_result(b):
    b["messages"][2]["content"].reverse()


def _anthropic_result_without_use(b):
    b["messages"][2]["content"][0]["tool_use_id"] = "toolu_other"


def _anthropic_forced_tool(b):
    b["tool_choice"] = {"type": "tool", "name": "act", "disable_parallel_tool_use": True}


def _anthropic_thinking_dropped(b):
    del b["messages"][1]["content"][0]


def _anthropic_train_call_last(b):
    # The K>=1 shape: the episode's first call after a TRAIN act call that carries no thinking.
    b["messages"][1]["content"] = b["messages"][1]["content"][1:]


def _anthropic_thinking_modified(b):
    b["messages"][1]["content"][0]["thinking"] = "plan, edited"


def _anthropic_thinking_moved(b):
    b["messages"][1]["content"][1]["id"] = "toolu_2"
    b["messages"][2]["content"][0]["tool_use_id"] = "toolu_2"


def _anthropic_small_budget(b):
    b["thinking"]["budget_tokens"] = 512


def _anthropic_budget_over_max(b):
    b["max_tokens"] = 4096


def _anthropic_temperature(b):
    b["temperature"] = 0.2


def _anthropic_five_marks(b):
    for block in b["messages"][0]["content"] + b["system"] + b["tools"]:
        block["cache_control"] = {"type": "ephemeral"}
    b["messages"][2]["content"][1]["cache_control"] = {"type": "ephemeral"}


def _anthropic_many_large_images(b):
    image = {"type": "image", "source": {"type": "base64", "media_type": "image/jpeg",
                                         "data": b64(jpeg(pr.ANTHROPIC_MANY_IMAGES_MAX_PX + 1, 2))}}
    b["messages"][0]["content"] = [image] * (pr.ANTHROPIC_MANY_IMAGES + 1) + [{"type": "text", "text": "x"}]


def _anthropic_too_many_images(b):
    image = b["messages"][0]["content"][1]
    b["messages"][0]["content"] = [image] * (pr.ANTHROPIC_MAX_IMAGES + 1)


def _gemini_response_without_call(b):
    del b["contents"][1]


def _gemini_unequal_responses(b):
    b["contents"][2]["parts"] *= 2


def _gemini_signature_dropped(b):
    del b["contents"][1]["parts"][0]["thoughtSignature"]


def _gemini_placeholder_for_own_call(b):
    b["contents"][1]["parts"][0]["thoughtSignature"] = b64(b"skip_thought_signature_validator")


def _gemini_made_up_signature(b):
    b["contents"][1]["parts"][0]["function_call"]["args"] = {**ARGS, "execution_note": "injected"}
    b["contents"][1]["parts"][0]["thoughtSignature"] = b64(b"not a signature")


def _gemini_too_many_images(b):
    image = b["contents"][0]["parts"][1]
    b["contents"][0]["parts"] = [image] * (pr.GEMINI_MAX_IMAGES + 1)


#: (rule id, how the good body is broken). Every registered rule has at least one.
BREAKS = [
    ("openai_chat.strict_schema", lambda b: _strict_max_length(b, "function")),
    ("openai_chat.tool_messages", _chat_drop_tool_message),
    ("openai_chat.known_fields", _chat_thinking_blocks),
    ("openai_chat.known_fields", _chat_cache_control),
    ("openai_chat.images", _chat_many_images),
    ("openai_responses.strict_schema", lambda b: _strict_max_length(b, "responses")),
    ("openai_responses.tool_outputs", _responses_drop_output),
    ("openai_responses.tool_outputs", _responses_output_without_call),
    ("openai_responses.reasoning_items", _responses_reasoning_unknown),
    ("openai_responses.reasoning_items", _responses_reasoning_without_following),
    ("openai_responses.known_fields", _responses_cache_control),
    ("openai_responses.known_fields", _responses_breakpoint_on_old_model),
    ("openai_responses.images", _responses_many_images),
    ("anthropic.roles", _anthropic_first_assistant),
    ("anthropic.roles", _anthropic_system_role),
    ("anthropic.tool_result_placement", _anthropic_text_before_result),
    ("anthropic.tool_result_placement", _anthropic_result_without_use),
    ("anthropic.tool_choice_with_thinking", _anthropic_forced_tool),
    ("anthropic.thinking_first", _anthropic_thinking_dropped),
    ("anthropic.thinking_first", _anthropic_train_call_last),
    ("anthropic.thinking_unmodified", _anthropic_thinking_modified),
    ("anthropic.thinking_unmodified", _anthropic_thinking_moved),
    ("anthropic.thinking_budget", _anthropic_small_budget),
    ("anthropic.thinking_budget", _anthropic_budget_over_max),
    ("anthropic.thinking_sampling", _anthropic_temperature),
    ("anthropic.cache_breakpoints", _anthropic_five_marks),
    ("anthropic.images", _anthropic_many_large_images),
    ("anthropic.images", _anthropic_too_many_images),
    ("gemini.function_turns", _gemini_response_without_call),
    ("gemini.function_turns", _gemini_unequal_responses),
    ("gemini.thought_signatures", _gemini_signature_dropped),
    ("gemini.thought_signatures", _gemini_placeholder_for_own_call),
    ("gemini.thought_signatures", _gemini_made_up_signature),
    ("gemini.images", _gemini_too_many_images),
]


@pytest.mark.parametrize("wire", pr.WIRES)
def test_the_good_body_of_each_wire_format_breaks_no_rule(wire):
    ledger = pr.Ledger()
    assert pr.check(wire, GOOD[wire](ledger), ledger) == []


@pytest.mark.parametrize("rule_id,breaking", BREAKS, ids=[f"{r}:{f.__name__.strip('_')}" for r, f in BREAKS])
def test_each_documented_rule_refuses_a_body_that_breaks_it(rule_id, breaking):
    wire = rule_id.split(".", 1)[0]
    ledger = pr.Ledger()
    body = GOOD[wire](ledger)
    breaking(body)
    found = pr.check(wire, body, ledger)
    assert rule_id in [v.rule for v in found], found
    assert all(v.message for v in found)


def test_every_registered_rule_has_a_body_that_breaks_it():
    registered = {f"{wire}.{name}" for wire, rules in pr.RULES.items() for name in rules}
    assert registered == {r for r, _ in BREAKS}


def test_cache_breakpoints_are_known_fields_only_for_the_models_the_openai_sdk_names():
    assert [pr.supports_cache_breakpoints(m) for m in ("gpt-5.6", "openai/gpt-5.7-mini", "gpt-6", "gpt-5",
                                                       "gpt-4.1", "o3")] == [True, True, True, False, False, False]
    ledger = pr.Ledger()
    body = responses_body(ledger)
    body["model"] = "gpt-5.6"
    _responses_breakpoint_on_old_model(body)
    assert pr.check("openai_responses", body, ledger) == []


def _signed_request(ledger: pr.Ledger, shots: int):
    """A request with K=``shots`` TRAIN windows and three LIVE calls whose thinking the ledger signed."""
    from roboicl_core.requests import RequestBuilder
    from roboicl_core.types import ActCall, Exchange, Interaction
    from tests.support import icl_helpers as h

    spec = h.bimanual_spec()
    bundle = build_train_bundle([h.trajectory(spec, 30, source_id=f"d{i}") for i in range(shots)], spec, 5, 2) \
        if shots else None
    builder = RequestBuilder(spec, h.toy_task(spec, 40), 5, train=bundle, runtime_calibration=h.calibration(),
                             selector=SELECTORS["full"](), slots=25, max_steps=40)
    chunks = []
    for chunk in h.chain(spec, [0, 5, 10, 15], horizon=5):
        call = chunk.exchanges[0].call
        thought = f"plan for {call.call_id}"
        signature = ledger.sign("thinking", thought, call.call_id)
        ledger.thinking[signature] = (thought, call.call_id)
        signed = ActCall(call.call_id, call.arguments,
                         reasoning=({"type": "thinking", "thinking": thought, "signature": signature},))
        chunks.append(Interaction(**{**chunk.__dict__, "exchanges": (Exchange(signed, chunk.exchanges[0].receipt),)}))
    return builder.build(chunks, chunks[-1].end_observation)


@pytest.mark.parametrize("shots", [0, 1, 3])
def test_the_native_anthropic_format_with_thinking_breaks_no_anthropic_rule(shots):
    ledger = pr.Ledger()
    request = _signed_request(ledger, shots)
    body = providers.to_anthropic(request, "claude-sonnet-4-5", max_tokens=8192,
                                  thinking={"type": "enabled", "budget_tokens": 4096})
    assert pr.check("anthropic", body, ledger) == []
    assert body["tool_choice"]["type"] == "auto"
    closing = [t for t in body["messages"] if t["role"] == "assistant" and t["content"][0]["type"] == "text"]
    assert len(closing) == (1 if shots else 0)
    plain = providers.to_anthropic(request, "claude-sonnet-4-5")  # thinking off: forced tool, no closing turn
    assert plain["tool_choice"]["type"] == "tool" and all(
        t["content"][-1]["type"] == "tool_use" for t in plain["messages"] if t["role"] == "assistant")


# ---- the server answers a violation as the provider does ---------------------------------------------


@pytest.fixture(scope="module")
def rules():
    with pr.RuleServer(lifetime_s=900) as server:
        yield server


@pytest.fixture
def srv(rules):
    rules.fresh()
    yield rules
    rules.fresh()


def _post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(url, json.dumps(body).encode(), {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


@pytest.mark.parametrize("wire,path,breaking,error", [
    ("openai_chat", "/v1/chat/completions", lambda b: _strict_max_length(b, "function"),
     lambda e: e["error"]["type"] == "invalid_request_error" and e["error"]["code"] == "invalid_function_parameters"),
    ("openai_responses", "/v1/responses", _responses_drop_output,
     lambda e: e["error"]["message"] == "No tool output found for function call call_1."),
    ("anthropic", "/v1/messages", _anthropic_forced_tool,
     lambda e: e == {"type": "error", "error": {"type": "invalid_request_error",
                                                "message": "Thinking may not be enabled when tool_choice forces tool use."}}),
    ("gemini", "/v1beta/models/gemini-3-pro-preview:generateContent", _gemini_signature_dropped,
     lambda e: e["error"]["status"] == "INVALID_ARGUMENT" and "missing a thought_signature" in e["error"]["message"]),
])
def test_a_violation_is_answered_with_the_providers_status_and_error_shape(srv, wire, path, breaking, error):
    body = GOOD[wire](srv.ledger)
    good_status, good = _post(srv.url + path, body)
    assert good_status == 200 and srv.violations == []
    breaking(body)
    status, answer = _post(srv.url + path, body)
    assert status == 400 and error(answer), answer
    assert [v.wire for v in srv.violations] == [wire] and srv.bodies[wire] == 2


def test_a_thinking_reply_carries_signatures_the_next_request_must_replay(srv):
    body = anthropic_body(srv.ledger)
    status, reply = _post(srv.url + "/v1/messages", body)
    assert status == 200
    thinking, use = reply["content"]
    assert thinking["type"] == "thinking" and srv.ledger.thinking[thinking["signature"]] == (thinking["thinking"], use["id"])
    assert use["input"]["actions"] == [[0.0] * 7] * 2  # the shape the act schema asks for


# ---- episodes through litellm ---------------------------------------------------------------------------

#: Toy-arm episodes: H=3 rows and 18 steps give 6 calls when every chunk executes.
TOY_H, TOY_STEPS = 3, 18
ANTHROPIC, OPENAI, OPENAI_56 = "anthropic/claude-sonnet-4-5", "openai/gpt-5", "openai/gpt-5.6"
GEMINI, GEMINI_25 = "gemini/gemini-3-pro-preview", "gemini/gemini-2.5-flash"
MATRIX = (
    [(ANTHROPIC, path, k, effort) for path in ("chat", "responses") for k in (0, 1, 3) for effort in (None, "high")]
    + [(OPENAI, path, k, effort) for path in ("chat", "responses") for k in (0, 1) for effort in (None, "low")]
    + [(GEMINI, path, k, effort) for path in ("chat", "responses") for k in (0, 1) for effort in (None, "low")]
    + [(GEMINI_25, "chat", 1, "low"), (OPENAI_56, "responses", 1, "low")]
)


def api_base(url: str, name: str) -> str:
    if name.startswith("anthropic/"):
        return url
    return url + ("/v1beta" if name.startswith("gemini/") else "/v1")


def litellm_model(srv, name: str, path: str, effort: str | None):
    from roboicl_litellm.backend import LiteLLMModel

    return LiteLLMModel(name, api_base=api_base(srv.url, name), api_key=KEY, api_mode=path, reasoning_effort=effort,
                        max_attempts=1, sleep=lambda s: None)


@pytest.fixture(scope="module")
def toy():
    from roboicl_core.demo_store import record_demonstration
    from tests.support.toy_arm import REACH_TASK, ToyArm

    arm = ToyArm()
    demos = [record_demonstration(arm, REACH_TASK, layout=REACH_TASK.demo_layout(i), seed=i) for i in range(3)]
    yield arm, REACH_TASK, demos
    arm.close()


def _table_row(name, path, k, effort, srv, calls) -> str:
    return (f"| {name} | {path} | K={k} | {effort or 'off'} | bodies {sum(srv.bodies.values())} | "
            f"violations {len(srv.violations)} | calls {calls} |")


@pytest.mark.parametrize("name,path,k,effort", MATRIX,
                         ids=[f"{n.split('/')[1]}-{p}-K{k}-{e or 'off'}" for n, p, k, e in MATRIX])
def test_toy_episodes_through_litellm_break_no_provider_rule(srv, toy, name, path, k, effort):
    arm, task, demos = toy
    train = build_train_bundle(demos[:k], arm.spec, TOY_H, 2) if k else None
    settings = EpisodeSettings(slots=5, step_limit=TOY_STEPS, horizon=TOY_H)
    try:
        result = run_episode(arm, task, 0, 0, litellm_model(srv, name, path, effort), SELECTORS["anchored"](),
                             settings, train=train)
        calls = result.model_calls
    except Exception as exc:  # noqa: BLE001 - a refused request stops the episode; the violations say why
        calls = f"stopped: {type(exc).__name__}"
    print(_table_row(name, path, k, effort, srv, calls))
    assert [(v.rule, v.message) for v in srv.violations] == []
    assert calls == sum(srv.bodies.values()) >= 5
    wire = pr.wire_of(srv.requests[-1].path)
    assert wire == {"anthropic": "anthropic", "gemini": "gemini"}.get(name.split("/")[0],
                                                                     "openai_chat" if path == "chat" else "openai_responses")


def _assistant_turns(body: dict) -> list[list[dict]]:
    return [m["content"] for m in body["messages"] if m["role"] == "assistant"]


@pytest.mark.parametrize("path", ["chat", "responses"])
def test_claude_with_reasoning_gets_each_calls_thinking_back_with_that_call(srv, toy, path):
    arm, task, demos = toy
    train = build_train_bundle(demos[:1], arm.spec, TOY_H, 2)
    run_episode(arm, task, 0, 0, litellm_model(srv, ANTHROPIC, path, "high"), SELECTORS["full"](),
                EpisodeSettings(slots=25, step_limit=TOY_STEPS, horizon=TOY_H), train=train)
    assert srv.violations == [] and len(srv.requests) >= 5
    last = srv.requests[-1].body
    assert last["tool_choice"]["type"] == "auto" and last["thinking"]["type"] == "enabled"
    turns = _assistant_turns(last)
    closing = [t for t in turns if t and t[0]["type"] == "text"]
    assert [t[0]["text"] for t in closing] == [providers.TRAIN_CLOSED]
    live = turns[turns.index(closing[0]) + 1:]
    assert len(live) == len(srv.requests) - 1  # every earlier call of the episode is in full memory
    for turn in live:
        thinking, use = turn
        assert thinking["type"] == "thinking" and srv.ledger.thinking[thinking["signature"]] == (
            thinking["thinking"], use["id"])
    train_turns = turns[: turns.index(closing[0])]
    assert train_turns and all([b["type"] for b in t] == ["tool_use"] for t in train_turns)
    marks = json.dumps(last).count('"cache_control"')
    assert 1 <= marks <= pr.ANTHROPIC_MAX_CACHE_BLOCKS  # cache marks on both paths


@pytest.mark.parametrize("name,marked", [(OPENAI_56, True), (OPENAI, False)])
def test_openai_models_that_take_per_block_cache_breakpoints_get_them_on_the_responses_path(srv, toy, name, marked):
    arm, task, demos = toy
    run_episode(arm, task, 0, 0, litellm_model(srv, name, "responses", None), SELECTORS["anchored"](),
                EpisodeSettings(slots=5, step_limit=TOY_STEPS, horizon=TOY_H),
                train=build_train_bundle(demos[:1], arm.spec, TOY_H, 2))
    assert srv.violations == [] and len(srv.requests) >= 5
    counts = [json.dumps(r.body).count('"prompt_cache_breakpoint"') for r in srv.requests]
    assert all(1 <= c <= 4 for c in counts) if marked else counts == [0] * len(counts)


@pytest.mark.parametrize("options,knob", [
    ({"temperature": 0.2, "reasoning_effort": "low"}, "model.temperature=0.2"),
    ({"max_output_tokens": 2000, "reasoning_effort": "high"}, "model.max_output_tokens=2000"),
    ({"max_output_tokens": 1024, "reasoning_effort": "minimal"}, "model.max_output_tokens=1024"),
])
def test_options_anthropic_refuses_with_thinking_are_refused_before_any_call(srv, options, knob):
    from roboicl_core.provider_kit import ProviderConfigError
    from roboicl_litellm.backend import LiteLLMModel

    with pytest.raises(ProviderConfigError, match=re.escape(knob)):
        LiteLLMModel(ANTHROPIC, api_base=srv.url, api_key=KEY, sleep=lambda s: None, **options)
    assert srv.requests == []


def test_options_anthropic_takes_with_thinking_still_build_a_model(srv):
    from roboicl_litellm.backend import LiteLLMModel

    for options in ({"temperature": 1, "reasoning_effort": "low"}, {"max_output_tokens": 4097, "reasoning_effort": "high"},
                    {"temperature": 0.2, "max_output_tokens": 100}):
        assert LiteLLMModel(ANTHROPIC, api_base=srv.url, api_key=KEY, **options).reasoning_effort == options.get(
            "reasoning_effort")


# ---- the main job's embodiment and a bimanual task (simulators) --------------------------------------------


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("rules-demos")


def _suite_settings(srv, tmp_path: Path, store: Path, embodiment: str, task: str, k: int, name: str, path: str,
                    effort: str | None, step_limit: int):
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from roboicl_core import plugins
    from roboicl_core.settings import resolve

    overrides = [f"embodiment={embodiment}", f"task={task}", f"shots={k}", f"step_limit={step_limit}", "layouts=1",
                 "video=false", "model=litellm", f"model.name={name}", f"model.api_key={KEY}",
                 f"model.api_base={api_base(srv.url, name)}", f"model.api_mode={path}", "model.max_attempts=1",
                 f"run_dir={tmp_path / 'run'}", f"demo_store={store}"]
    if effort:
        overrides.append(f"model.reasoning_effort={effort}")
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


SIM = [
    ("franka", "lift", 3, ANTHROPIC, "chat", "high"),
    ("franka", "lift", 1, ANTHROPIC, "chat", "high"),
    ("franka", "lift", 1, ANTHROPIC, "responses", "high"),
    ("franka", "lift", 0, ANTHROPIC, "responses", "high"),
    ("franka", "lift", 1, GEMINI, "chat", "low"),
    ("franka", "lift", 1, OPENAI, "responses", "low"),
    ("franka", "lift", 1, ANTHROPIC, "chat", None),
    ("bimanual", "pick_by_language", 1, ANTHROPIC, "chat", "high"),
    ("bimanual", "pick_by_language", 0, ANTHROPIC, "responses", "high"),
    ("bimanual", "pick_by_language", 1, GEMINI, "responses", "low"),
    ("bimanual", "pick_by_language", 1, OPENAI, "chat", None),
]


@pytest.mark.slow
@pytest.mark.parametrize("embodiment,task,k,name,path,effort", SIM,
                         ids=[f"{e}-{t}-K{k}-{n.split('/')[1]}-{p}-{r or 'off'}" for e, t, k, n, p, r in SIM])
def test_simulator_episodes_through_litellm_break_no_provider_rule(srv, demo_store, tmp_path, embodiment, task, k,
                                                                   name, path, effort):
    from roboicl_core.evaluate import run_suite

    settings = _suite_settings(srv, tmp_path, demo_store, embodiment, task, k, name, path, effort, step_limit=60)
    rows = run_suite(settings, progress=False)
    calls = sum(int(r["model_calls"]) for r in rows)
    print(_table_row(f"{embodiment}/{task} {name}", path, k, effort, srv, calls))
    assert [(v.rule, v.message) for v in srv.violations] == []
    assert calls == sum(srv.bodies.values()) >= 5
    _fits_every_provider_at_the_image_cap(srv, settings.episode.image_cap)


def _fits_every_provider_at_the_image_cap(srv, cap: int) -> None:
    """A request holding ``cap`` of the largest images this episode sent stays within every provider's
    per-request image limits (count, pixels with more than 20 images, bytes as base64 in the body)."""
    sent = [(pr.wire_of(r.path), r.body) for r in srv.requests]
    images = [im for wire, body in sent for im in pr.images_of(wire, body)]
    assert images
    widest = max(max(pr.image_size(im)) for im in images)
    largest = max(len(im) for im in images)
    text = max(len(json.dumps(body)) - sum(4 * -(-len(im) // 3) for im in pr.images_of(wire, body))
               for wire, body in sent)
    projected = text + cap * 4 * -(-largest // 3)
    print(f"image cap {cap}: widest {widest} px, largest {largest} B, projected request {projected} B")
    assert cap <= min(pr.ANTHROPIC_MAX_IMAGES, pr.OPENAI_MAX_IMAGES, pr.GEMINI_MAX_IMAGES)
    assert widest <= (pr.ANTHROPIC_MANY_IMAGES_MAX_PX if cap > pr.ANTHROPIC_MANY_IMAGES else pr.ANTHROPIC_MAX_PX)
    assert largest <= pr.ANTHROPIC_MAX_IMAGE_BYTES
    assert projected <= min(pr.ANTHROPIC_MAX_REQUEST_BYTES, pr.OPENAI_MAX_REQUEST_BYTES, pr.GEMINI_MAX_REQUEST_BYTES)
