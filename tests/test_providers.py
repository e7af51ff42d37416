"""Wire formats. Golden snapshots live in tests/golden/; regenerate them after an intended format
change with ``ROBOICL_UPDATE_GOLDEN=1 pytest tests/test_providers.py`` and review the diff."""

import base64
import json
import os
from pathlib import Path

import pytest

from roboicl_core.demos import build_train_bundle
from roboicl_core.grammar import TextPart, UserMessage
from roboicl_core.memory import SELECTORS
from roboicl_core.provider_kit import to_anthropic, to_chat_completions, to_responses
from roboicl_core.requests import Request, RequestBuilder, prefix_is_stable
from roboicl_core.types import ActCall, Exchange, Interaction, InvalidActionReceipt
from tests.support import icl_helpers as h

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("ROBOICL_UPDATE_GOLDEN", "") not in ("", "0")

RS = {"type": "reasoning", "id": "rs_1", "summary": [], "encrypted_content": "opaque=="}
THINKING = {"type": "thinking", "thinking": "plan", "signature": "sig=="}


def small_request() -> tuple[RequestBuilder, Request]:
    spec = h.bimanual_spec()
    bundle = build_train_bundle([h.trajectory(spec, 30, source_id="golden-demo")], spec, 5, 3)
    builder = RequestBuilder(
        spec, h.toy_task(spec, 40), 5, train=bundle, runtime_calibration=h.calibration(),
        selector=SELECTORS["anchored"](), slots=2, max_steps=40,
    )
    its = h.chain(spec, [0, 5, 10, 15], horizon=5)
    first = its[0]
    call = ActCall(first.exchanges[0].call.call_id, first.exchanges[0].call.arguments, reasoning=(RS, THINKING))
    its[0] = Interaction(**{**first.__dict__, "exchanges": (Exchange(call, first.exchanges[0].receipt),)})
    bad = Exchange(h.act_call(spec, "call_bad", 5, "too far"), InvalidActionReceipt(15, "row 2 exceeds 0.03 m").to_json())
    return builder, builder.build(its, its[-1].end_observation, [bad])


def check_golden(name: str, payload: dict) -> None:
    path = GOLDEN / f"{name}.json"
    text = json.dumps(payload, indent=1, sort_keys=False, ensure_ascii=False) + "\n"
    if UPDATE or not path.exists():
        if not UPDATE:
            pytest.fail(f"golden {path.name} is missing; run with ROBOICL_UPDATE_GOLDEN=1 to create it")
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(text)
    assert text == path.read_text(), f"{path.name} changed; rerun with ROBOICL_UPDATE_GOLDEN=1 if intended"


@pytest.fixture(scope="module")
def request_():
    return small_request()[1]


def test_golden_neutral(request_):
    check_golden("request_neutral", request_.to_json())


def test_golden_chat_completions(request_):
    payload = to_chat_completions(request_, "openai/gpt-test")
    check_golden("request_chat_completions", payload)
    assert payload["tool_choice"] == {"type": "function", "function": {"name": "act"}}
    assert payload["parallel_tool_calls"] is False
    msgs = payload["messages"]
    assert msgs[0] == {"role": "system", "content": request_.instructions}
    for i, m in enumerate(msgs):
        if m["role"] == "assistant":
            (tc,) = m["tool_calls"]
            assert msgs[i + 1] == {"role": "tool", "tool_call_id": tc["id"], "content": msgs[i + 1]["content"]}
    image = next(p for m in msgs if m["role"] == "user" for p in m["content"] if p["type"] == "image_url")
    assert image["image_url"]["url"].startswith("data:image/jpeg;base64,/9j/")
    assert image["image_url"]["detail"] == "original"
    assert "cache_control" not in json.dumps(payload)
    # A call's Anthropic thinking goes back on its own assistant turn (litellm sends it first there).
    assert [m.get("thinking_blocks") for m in msgs if m.get("thinking_blocks")] == [[THINKING]]
    assert "maxLength" not in json.dumps(payload["tools"])  # outside OpenAI's strict subset


def test_golden_responses(request_):
    payload = to_responses(request_, "gpt-test")
    check_golden("request_responses", payload)
    assert payload["tool_choice"] == {"type": "function", "name": "act"}
    assert payload["parallel_tool_calls"] is False and payload["store"] is False
    assert payload["tools"][0]["strict"] is True and payload["tools"][0]["type"] == "function"
    assert payload["prompt_cache_key"] == "roboicl-" + request_.stable_prefix_hash[:32]
    items = payload["input"]
    kinds = [i.get("type", i.get("role")) for i in items]
    assert kinds.count("function_call") == kinds.count("function_call_output") == 3 + 3  # TRAIN, LIVE shown + tail
    assert kinds.count("reasoning") == 1  # Anthropic thinking is not replayed to OpenAI
    assert kinds[kinds.index("reasoning") + 1] == "function_call"
    img = next(p for i in items if i.get("role") == "user" for p in i["content"] if p["type"] == "input_image")
    assert img["detail"] == "original" and img["image_url"].startswith("data:image/jpeg;base64,")
    marked = to_responses(request_, "gpt-test", cache_breakpoints=True)
    assert json.dumps(marked).count("prompt_cache_breakpoint") == len(request_.mark_indices)


def test_golden_anthropic(request_):
    payload = to_anthropic(request_, "claude-test")
    check_golden("request_anthropic", payload)
    assert payload["tool_choice"] == {"type": "tool", "name": "act", "disable_parallel_tool_use": True}
    turns = payload["messages"]
    assert turns[0]["role"] == "user"
    assert all(a["role"] != b["role"] for a, b in zip(turns, turns[1:]))  # strict alternation
    for a, b in zip(turns, turns[1:]):
        if a["role"] == "assistant":
            use = a["content"][-1]
            assert use["type"] == "tool_use" and isinstance(use["input"], dict)
            assert b["content"][0] == {"type": "tool_result", "tool_use_id": use["id"], "content": b["content"][0]["content"]}
    thinking = [c for t in turns if t["role"] == "assistant" for c in t["content"] if c["type"] == "thinking"]
    assert thinking == [THINKING]
    image = next(c for t in turns for c in t["content"] if c["type"] == "image")
    assert image["source"]["media_type"] == "image/jpeg"
    assert base64.b64decode(image["source"]["data"])[:2] == b"\xff\xd8"


def test_anthropic_keeps_the_last_four_marks():
    spec = h.bimanual_spec()
    b = RequestBuilder(spec, h.toy_task(spec), 15, train=None, runtime_calibration=h.calibration(),
                       selector=SELECTORS["full"](), slots=25, max_steps=700)
    its = h.chain(spec, list(range(0, 91, 15)))
    req = b.build(its, its[-1].end_observation, [])
    assert len(req.mark_indices) == 7  # prefix + 6 closed chunks
    payload = to_anthropic(req, "claude-test")
    marked = [c for t in payload["messages"] for c in t["content"] if "cache_control" in c]
    assert len(marked) == 4
    assert [c["text"] for c in marked] == [f'<OBSERVATION_END step="{s}"/>' for s in (45, 60, 75, 90)]
    assert all(c["cache_control"] == {"type": "ephemeral"} for c in marked)
    chat = to_chat_completions(req, "anthropic/claude-test", cache_control=True)
    assert json.dumps(chat).count('"cache_control"') == 4


def test_unparseable_arguments_still_form_a_tool_use():
    spec = h.bimanual_spec()
    b = RequestBuilder(spec, h.toy_task(spec), 15, train=None, runtime_calibration=None,
                       selector=SELECTORS["anchored"](), slots=5, max_steps=700)
    obs = h.observation(spec, 0)
    bad = Exchange(ActCall("call_x", "{not json"), InvalidActionReceipt(0, "not JSON").to_json())
    payload = to_anthropic(b.build([], obs, [bad]), "claude-test")
    use = payload["messages"][-2]["content"][-1]
    assert use["input"] == {"unparsed_arguments": "{not json"}


def test_wire_prefixes_stay_byte_identical_across_calls():
    builder, _ = small_request()
    spec = builder.spec
    its = h.chain(spec, [0, 5, 10, 15, 20, 25], horizon=5)
    r1 = builder.build(its[:3], its[2].end_observation, [])
    r2 = builder.build(its, its[-1].end_observation, [])
    assert prefix_is_stable(r1, r2)
    for convert, key in ((to_responses, "input"), (to_chat_completions, "messages")):
        a, b = convert(r1, "m")[key], convert(r2, "m")[key]
        # at least stable_length wire items cover the stable messages (reasoning adds items)
        n = r1.stable_length
        assert json.dumps(a[:n]) == json.dumps(b[:n])


def test_token_estimates():
    spec = h.bimanual_spec()
    img = h.observation(spec, 0)
    from roboicl_core.grammar import ImagePart
    from roboicl_core.images import ImageCache

    enc = ImageCache().encode_observation(img, spec)
    messages = (
        UserMessage((TextPart("x" * 400, cache_mark=True),)),
        UserMessage((TextPart("y" * 400), ImagePart.of(enc))),
    )
    req = Request("i" * 40, {"name": "act"}, messages, "h" * 64, 1)
    head = (40 + len(json.dumps({"name": "act"}))) // 4 + 1
    per_image = -(-24 * 6 // 750)
    assert req.estimated_tokens == head + 100 + 100 + per_image
    assert req.cacheable_share == pytest.approx((head + 100) / (head + 200 + per_image))
