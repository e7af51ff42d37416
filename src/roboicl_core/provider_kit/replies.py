"""Reply parsing: the one ``act`` call of a provider reply, or the reason the model reads instead.

A reply must hold exactly one ``act`` tool call whose arguments are a JSON object; anything else (no
call, several, another tool, arguments that are not JSON or not an object, a reply cut off at the
output-token limit) is a reason the model reads in its next request. :func:`parse_chat_reply` reads
the Chat Completions shape and :func:`parse_responses_reply` the Responses shape, as plain JSON
(:func:`response_json` turns an SDK's response object into it). :func:`answer_text` is the text
answer of a Chat Completions reply (a judge that answers in JSON, not through a tool).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

from ..grammar import ACT
from ..types import ActCall


def response_json(obj: Any) -> Any:
    """A provider SDK's response object (a pydantic model, a mapping) as plain JSON-able data."""
    if hasattr(obj, "model_dump"):
        try:
            return obj.model_dump(mode="json", exclude_none=False)
        except TypeError:
            return obj.model_dump()
    if isinstance(obj, Mapping):
        return dict(obj)
    return json.loads(json.dumps(obj, default=str))


def snippet(text: Any, limit: int = 160) -> str:
    """``text`` on one line, cut to ``limit`` characters (an ellipsis marks the cut)."""
    s = " ".join(str(text or "").split())
    return s if len(s) <= limit else s[: limit - 1] + "…"


ONE_CALL = "Answer with exactly one act tool call per turn."
UNDECODABLE_ARGUMENTS = (
    "the act call's arguments could not be decoded: they hold a number with thousands of digits or "
    "lists nested thousands deep; actions is a flat list of rows of ordinary decimal numbers. " + ONE_CALL
)


def _check_call(name: Any, arguments: Any, count: int, text: str, cut_off: bool) -> str | None:
    if count == 0:
        if cut_off:
            return ("the reply was cut off at the output-token limit before it held an act tool call; "
                    f"keep reasoning shorter. {ONE_CALL}")
        said = f' (it held text only: "{snippet(text)}")' if text.strip() else ""
        return f"the reply held no act tool call{said}. {ONE_CALL}"
    if count > 1:
        return f"the reply held {count} tool calls, so none was executed. {ONE_CALL}"
    if name != ACT:
        return f"the reply called a tool named {snippet(name, 40)!r}; the only tool is act. {ONE_CALL}"
    if not isinstance(arguments, str):
        return "the act call carried no argument string; send one JSON object with actions and execution_note."
    try:
        value = json.loads(arguments)
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        detail = f"{exc.msg} at column {exc.colno}" if isinstance(exc, json.JSONDecodeError) else "unparsable"
        more = " (it was cut off at the output-token limit)" if cut_off else ""
        return (f"the act call's arguments are not valid JSON ({detail}){more}; send one JSON object "
                '{"actions": [[...], ...], "execution_note": "..."}.')
    if not isinstance(value, dict):
        return (f"the act call's arguments are JSON {type(value).__name__}, not an object; send "
                '{"actions": [[...], ...], "execution_note": "..."}.')
    return None


def parse_chat_reply(dump: Mapping[str, Any]) -> tuple[ActCall | None, str | None]:
    """The act call of a Chat Completions reply (litellm's OpenAI-shaped form for every provider)."""
    choices = dump.get("choices") or []
    if not choices:
        return None, f"the reply held no choices and no act tool call. {ONE_CALL}"
    choice = choices[0] or {}
    message = choice.get("message") or {}
    calls = [c for c in (message.get("tool_calls") or []) if c]
    cut_off = choice.get("finish_reason") == "length"
    fn = (calls[0].get("function") or {}) if len(calls) == 1 else {}
    error = _check_call(fn.get("name"), fn.get("arguments"), len(calls), str(message.get("content") or ""),
                        cut_off)
    if error:
        return None, error
    thinking = message.get("thinking_blocks") or (message.get("provider_specific_fields") or {}).get(
        "thinking_blocks") or ()
    call_id = calls[0].get("id") or "call_" + hashlib.sha256(fn["arguments"].encode()).hexdigest()[:16]
    return ActCall(call_id=str(call_id), arguments=fn["arguments"],
                   reasoning=tuple(dict(t) for t in thinking if isinstance(t, Mapping))), None


def parse_responses_reply(dump: Mapping[str, Any]) -> tuple[ActCall | None, str | None]:
    """The act call of a Responses reply; reasoning items ride along for replay."""
    output = [o for o in (dump.get("output") or []) if isinstance(o, Mapping)]
    calls = [o for o in output if o.get("type") == "function_call"]
    text = " ".join(
        str(c.get("text") or "")
        for o in output if o.get("type") == "message"
        for c in (o.get("content") or []) if isinstance(c, Mapping)
    )
    cut_off = dump.get("status") == "incomplete"
    first = calls[0] if len(calls) == 1 else {}
    error = _check_call(first.get("name"), first.get("arguments"), len(calls), text, cut_off)
    if error:
        return None, error
    reasoning = tuple(
        {k: v for k, v in o.items() if v is not None} for o in output if o.get("type") == "reasoning"
    )
    call_id = first.get("call_id") or first.get("id") or "call_0"
    return ActCall(call_id=str(call_id), arguments=first["arguments"], reasoning=reasoning), None


def answer_text(dump: Mapping[str, Any]) -> str | None:
    """The text of a Chat Completions reply's first choice (content parts joined), ``None`` without."""
    choices = dump.get("choices") or []
    if not choices:
        return None
    message = (choices[0] or {}).get("message") or {}
    content = message.get("content")
    if isinstance(content, list):  # some providers return content parts
        content = "".join(str(p.get("text", "")) for p in content if isinstance(p, Mapping))
    return content if isinstance(content, str) else None


__all__ = ["ONE_CALL", "UNDECODABLE_ARGUMENTS", "answer_text", "parse_chat_reply", "parse_responses_reply",
           "response_json", "snippet"]
