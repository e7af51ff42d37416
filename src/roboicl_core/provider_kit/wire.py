"""Wire formats: a provider-neutral ``Request`` as OpenAI Chat Completions, OpenAI Responses or
Anthropic Messages payloads (plain JSON-able dicts; no SDK, no network).

All three force the one ``act`` tool and forbid parallel calls, except with extended thinking on
(``force_tool=False``, or a ``thinking`` argument to ``to_anthropic``): Anthropic refuses a forced
tool then, so the tool is offered with ``tool_choice`` auto and a reply without it is a zero-step
notice. Images go as base64 JPEG data. Cache marks become ``cache_control: {"type": "ephemeral"}``
on Anthropic (at most 4 blocks: the last 4 marks are kept, since a later breakpoint also covers
everything before it), in Chat Completions (``cache_control=True``, which litellm passes to
Anthropic) and in Responses (``cache_control=True``, which litellm's Responses bridge keeps on the
text block it sends to Anthropic); OpenAI caches prefixes implicitly, so Responses gets a
``prompt_cache_key`` derived from the stable prefix hash.

Where the wire differs from the neutral request (the grammar itself is unchanged):

* **Reasoning replay.** A call's captured reasoning goes back on that call's own assistant turn, in
  the form each format carries it: Anthropic ``thinking``/``redacted_thinking`` blocks (signatures
  included) before its ``tool_use`` (Anthropic Messages) or as the message's ``thinking_blocks``
  (Chat Completions; litellm turns them into those blocks, first in the turn); OpenAI ``reasoning``
  items before its ``function_call`` (Responses; litellm's bridge to Anthropic also mints and reads
  back such items for thinking). Gemini's thought signatures ride in the call id litellm gives the
  call (``call_..__thought__<signature>``), which is replayed verbatim.
* **TRAIN closed as a finished turn** (``close_train=True``, used with reasoning on). A thinking
  provider reads a tool loop as one assistant turn: Anthropic requires the turn's assistant message
  to start with a thinking block, Gemini 3 validates the thought signatures of the current turn.
  A demonstration's ``act`` calls carry no thinking, so after the end-of-reference message one short
  assistant text turn (``TRAIN_CLOSED``) ends the demonstrations' turn; the TEST_RUNTIME calibration
  or the first LIVE observation then opens the episode's own turn, whose calls all carry their
  reasoning. It sits in the fixed prefix, so the cache prefix stays byte-identical across calls.
* **Strict schemas.** OpenAI's strict mode accepts a subset of JSON Schema (for strings only
  ``pattern`` and ``format``); the strict tools of Chat Completions and Responses get the ``act``
  schema with the keywords outside it dropped and a dropped ``maxLength`` stated in the property's
  description. The limit itself is unchanged: the instructions state it and validation enforces it.

"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from typing import Any

from ..grammar import END_OF_REFERENCE, ImagePart, Message, TextPart, ToolCall, ToolResult, UserMessage
from ..requests import Request

#: Anthropic accepts at most this many cache_control breakpoints per request.
ANTHROPIC_MAX_BREAKPOINTS = 4
DEFAULT_MAX_OUTPUT_TOKENS = 16384
#: The assistant turn that ends the demonstrations when reasoning is on (``close_train=True``).
TRAIN_CLOSED = "Reference read. I answer each observation of the active episode with one act call."
#: Reasoning item types of Anthropic thinking, replayed before a call's ``tool_use``.
THINKING_TYPES = ("thinking", "redacted_thinking")

#: JSON Schema keywords OpenAI's strict mode accepts, by the type they apply to (Structured
#: Outputs, "Supported schemas": https://developers.openai.com/api/docs/guides/structured-outputs);
#: any other keyword makes the request a 400 (``'maxLength' is not permitted``).
STRICT_KEYWORDS: dict[str, frozenset[str]] = {
    "any": frozenset({"type", "description", "title", "enum", "const", "anyOf", "$ref", "$defs", "definitions"}),
    "string": frozenset({"pattern", "format"}),
    "number": frozenset({"multipleOf", "maximum", "exclusiveMaximum", "minimum", "exclusiveMinimum"}),
    "integer": frozenset({"multipleOf", "maximum", "exclusiveMaximum", "minimum", "exclusiveMinimum"}),
    "array": frozenset({"items", "minItems", "maxItems"}),
    "object": frozenset({"properties", "required", "additionalProperties"}),
    "boolean": frozenset(),
    "null": frozenset(),
}


def data_url(part: ImagePart) -> str:
    return "data:image/jpeg;base64," + base64.b64encode(part.jpeg).decode("ascii")


def _kept_marks(request: Request, keep: int | None) -> set[tuple[int, int]]:
    """``(message, part)`` positions of cache marks, only the last ``keep`` of them."""
    marks = [
        (i, k)
        for i, m in enumerate(request.messages)
        if isinstance(m, UserMessage)
        for k, p in enumerate(m.parts)
        if isinstance(p, TextPart) and p.cache_mark
    ]
    if keep is not None:
        marks = marks[-keep:] if keep > 0 else []
    return set(marks)


def _reasoning_items(call: ToolCall, kinds: tuple[str, ...]) -> list[Any]:
    """Replayable reasoning items of one provider shape (others are dropped, not translated)."""
    return [
        dict(item) for item in call.reasoning if isinstance(item, Mapping) and item.get("type") in kinds
    ]


def _schema_types(node: Mapping[str, Any]) -> list[str]:
    kind = node.get("type")
    return [str(k) for k in kind] if isinstance(kind, list) else [str(kind)] if kind is not None else []


def strict_schema(node: Any) -> Any:
    """``node`` within OpenAI's strict-mode subset: unsupported keywords dropped, recursively.

    A dropped ``maxLength``/``minLength`` is stated in the property's description instead, so the
    model still reads the limit where the schema used to carry it.
    """
    if isinstance(node, list):
        return [strict_schema(v) for v in node]
    if not isinstance(node, Mapping):
        return node
    allowed = set(STRICT_KEYWORDS["any"])
    for kind in _schema_types(node):
        allowed |= STRICT_KEYWORDS.get(kind, frozenset())
    out: dict[str, Any] = {}
    for key, value in node.items():
        if key not in allowed:
            continue
        if key in ("properties", "$defs", "definitions") and isinstance(value, Mapping):
            out[key] = {name: strict_schema(sub) for name, sub in value.items()}
        elif key in ("items", "anyOf", "additionalProperties"):
            out[key] = strict_schema(value)
        else:
            out[key] = value
    limits = [f"at least {node['minLength']}" if "minLength" in node and "minLength" not in allowed else "",
              f"at most {node['maxLength']}" if "maxLength" in node and "maxLength" not in allowed else ""]
    said = " and ".join(x for x in limits if x)
    if said:
        note = f"{said} characters"
        out["description"] = f"{out['description']} ({note})" if out.get("description") else note.capitalize()
    return out


def _tool_parameters(tool: Mapping[str, Any]) -> Any:
    """The tool's parameters as a strict function carries them (the subset above when strict)."""
    return strict_schema(tool["parameters"]) if bool(tool.get("strict", True)) else tool["parameters"]


def _train_end(request: Request) -> int | None:
    """Index of the end-of-reference message (the last TRAIN message), ``None`` without TRAIN."""
    for i, m in enumerate(request.messages[: request.prefix_length]):
        if isinstance(m, UserMessage) and any(isinstance(p, TextPart) and p.text == END_OF_REFERENCE
                                              for p in m.parts):
            return i
    return None


def _wire_messages(request: Request, close_train: bool) -> list[tuple[int, Message | None]]:
    """``(index, message)`` in wire order; ``None`` stands for the TRAIN-closing assistant turn."""
    out: list[tuple[int, Message | None]] = list(enumerate(request.messages))
    end = _train_end(request) if close_train else None
    if end is not None:
        out.insert(end + 1, (-1, None))
    return out


# --------------------------------------------------------------------------------------------------
# OpenAI Chat Completions
# --------------------------------------------------------------------------------------------------


def to_chat_completions(
    request: Request,
    model: str,
    *,
    cache_control: bool = False,
    max_breakpoints: int = ANTHROPIC_MAX_BREAKPOINTS,
    close_train: bool = False,
    force_tool: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    """Chat Completions payload: system + user/assistant(tool_calls)/tool messages.

    ``cache_control=True`` adds Anthropic-style ``cache_control`` to the last marked text parts
    (litellm passes it through to Anthropic); OpenAI itself needs no marks. A call's Anthropic
    thinking goes back as its assistant message's ``thinking_blocks``. ``close_train`` and
    ``force_tool``: see the module docstring.
    """
    kept = _kept_marks(request, max_breakpoints) if cache_control else set()
    messages: list[dict[str, Any]] = [{"role": "system", "content": request.instructions}]
    for i, m in _wire_messages(request, close_train):
        if m is None:
            messages.append({"role": "assistant", "content": TRAIN_CLOSED})
        elif isinstance(m, UserMessage):
            content = []
            for k, p in enumerate(m.parts):
                if isinstance(p, TextPart):
                    block: dict[str, Any] = {"type": "text", "text": p.text}
                    if (i, k) in kept:
                        block["cache_control"] = {"type": "ephemeral"}
                else:
                    block = {"type": "image_url", "image_url": {"url": data_url(p), "detail": p.detail}}
                content.append(block)
            messages.append({"role": "user", "content": content})
        elif isinstance(m, ToolCall):
            turn: dict[str, Any] = {
                "role": "assistant",
                "content": None,
                "tool_calls": [
                    {
                        "id": m.call_id,
                        "type": "function",
                        "function": {"name": m.name, "arguments": m.arguments},
                    }
                ],
            }
            thinking = _reasoning_items(m, THINKING_TYPES)
            if thinking:
                turn["thinking_blocks"] = thinking
            messages.append(turn)
        elif isinstance(m, ToolResult):
            messages.append({"role": "tool", "tool_call_id": m.call_id, "content": m.output})
    tool = request.tool
    payload = {
        "model": model,
        "messages": messages,
        "tools": [
            {
                "type": "function",
                "function": {
                    "name": tool["name"],
                    "description": tool["description"],
                    "parameters": _tool_parameters(tool),
                    "strict": bool(tool.get("strict", True)),
                },
            }
        ],
        "tool_choice": {"type": "function", "function": {"name": tool["name"]}} if force_tool else "auto",
        "parallel_tool_calls": False,
    }
    payload.update(extra)
    return payload


# --------------------------------------------------------------------------------------------------
# OpenAI Responses
# --------------------------------------------------------------------------------------------------


def prompt_cache_key(request: Request, prefix: str = "roboicl-") -> str:
    return prefix + request.stable_prefix_hash[:32]


def to_responses(
    request: Request,
    model: str,
    *,
    cache_key: bool = True,
    cache_breakpoints: bool = False,
    cache_control: bool = False,
    max_breakpoints: int = ANTHROPIC_MAX_BREAKPOINTS,
    close_train: bool = False,
    force_tool: bool = True,
    **extra: Any,
) -> dict[str, Any]:
    """Responses payload: ``input`` items (messages, function_call, function_call_output).

    ``cache_control=True`` puts Anthropic-style ``cache_control`` on the last marked text parts (for
    Anthropic-family models behind litellm's Responses bridge, which keeps it on the text block it
    sends). ``cache_breakpoints=True`` writes OpenAI's per-block
    ``prompt_cache_breakpoint: {"mode": "explicit"}`` on the last marked text parts; the OpenAI SDK
    documents it for ``gpt-5.6`` and later models only (up to four written per request), so it is off
    by default. Both keep the last ``max_breakpoints`` marks. ``close_train`` and ``force_tool``: see
    the module docstring.
    """
    kept = _kept_marks(request, max_breakpoints) if cache_control or cache_breakpoints else set()
    items: list[dict[str, Any]] = []
    for i, m in _wire_messages(request, close_train):
        if m is None:
            items.append({"role": "assistant", "content": TRAIN_CLOSED})
        elif isinstance(m, UserMessage):
            content = []
            for k, p in enumerate(m.parts):
                if isinstance(p, TextPart):
                    block: dict[str, Any] = {"type": "input_text", "text": p.text}
                    if (i, k) in kept:
                        if cache_breakpoints:
                            block["prompt_cache_breakpoint"] = {"mode": "explicit"}
                        if cache_control:
                            block["cache_control"] = {"type": "ephemeral"}
                else:
                    block = {"type": "input_image", "image_url": data_url(p), "detail": p.detail}
                content.append(block)
            items.append({"role": "user", "content": content})
        elif isinstance(m, ToolCall):
            items.extend(_reasoning_items(m, ("reasoning",)))
            items.append(
                {"type": "function_call", "call_id": m.call_id, "name": m.name, "arguments": m.arguments}
            )
        elif isinstance(m, ToolResult):
            items.append({"type": "function_call_output", "call_id": m.call_id, "output": m.output})
    tool = request.tool
    payload: dict[str, Any] = {
        "model": model,
        "instructions": request.instructions,
        "tools": [
            {
                "type": "function",
                "name": tool["name"],
                "description": tool["description"],
                "parameters": _tool_parameters(tool),
                "strict": bool(tool.get("strict", True)),
            }
        ],
        "input": items,
        "tool_choice": {"type": "function", "name": tool["name"]} if force_tool else "auto",
        "parallel_tool_calls": False,
        "store": False,
    }
    if cache_key:
        payload["prompt_cache_key"] = prompt_cache_key(request)
    payload.update(extra)
    return payload


# --------------------------------------------------------------------------------------------------
# Anthropic Messages
# --------------------------------------------------------------------------------------------------


def _tool_input(arguments: str) -> dict[str, Any]:
    try:
        value = json.loads(arguments)
    except (TypeError, ValueError):
        value = None
    # tool_use.input must be an object; unparseable model output is replayed as a string field.
    return value if isinstance(value, dict) else {"unparsed_arguments": arguments}


def to_anthropic(
    request: Request,
    model: str,
    *,
    max_tokens: int = DEFAULT_MAX_OUTPUT_TOKENS,
    max_breakpoints: int = ANTHROPIC_MAX_BREAKPOINTS,
    close_train: bool | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """Messages payload: tool_use / tool_result blocks, ``cache_control`` on the last 4 marks.

    Consecutive user-side items (tool results, observations, gaps) form one user turn with the
    tool results first, as the Messages API requires after a ``tool_use`` turn. With a
    ``thinking`` argument that enables thinking, the tool is not forced and TRAIN is closed as a
    finished turn (``close_train``, default: whether thinking is on).
    """
    thinking_on = isinstance(extra.get("thinking"), Mapping) and extra["thinking"].get("type") != "disabled"
    close = thinking_on if close_train is None else close_train
    kept = _kept_marks(request, max_breakpoints)
    turns: list[dict[str, Any]] = []

    def user_blocks() -> list[dict[str, Any]]:
        if not turns or turns[-1]["role"] != "user":
            turns.append({"role": "user", "content": []})
        content: list[dict[str, Any]] = turns[-1]["content"]
        return content

    for i, m in _wire_messages(request, close):
        if m is None:
            turns.append({"role": "assistant", "content": [{"type": "text", "text": TRAIN_CLOSED}]})
        elif isinstance(m, UserMessage):
            blocks = user_blocks()
            for k, p in enumerate(m.parts):
                if isinstance(p, TextPart):
                    block: dict[str, Any] = {"type": "text", "text": p.text}
                    if (i, k) in kept:
                        block["cache_control"] = {"type": "ephemeral"}
                else:
                    block = {
                        "type": "image",
                        "source": {
                            "type": "base64",
                            "media_type": "image/jpeg",
                            "data": base64.b64encode(p.jpeg).decode("ascii"),
                        },
                    }
                blocks.append(block)
        elif isinstance(m, ToolCall):
            content = _reasoning_items(m, THINKING_TYPES)
            content.append({"type": "tool_use", "id": m.call_id, "name": m.name, "input": _tool_input(m.arguments)})
            turns.append({"role": "assistant", "content": content})
        elif isinstance(m, ToolResult):
            user_blocks().append({"type": "tool_result", "tool_use_id": m.call_id, "content": m.output})
    tool = request.tool
    payload: dict[str, Any] = {
        "model": model,
        "max_tokens": int(max_tokens),
        "system": [{"type": "text", "text": request.instructions}],
        "tools": [
            {"name": tool["name"], "description": tool["description"], "input_schema": tool["parameters"]}
        ],
        "tool_choice": ({"type": "auto", "disable_parallel_tool_use": True} if thinking_on
                        else {"type": "tool", "name": tool["name"], "disable_parallel_tool_use": True}),
        "messages": turns,
    }
    payload.update(extra)
    return payload


WIRE_FORMATS = {
    "chat_completions": to_chat_completions,
    "responses": to_responses,
    "anthropic": to_anthropic,
}


__all__ = [
    "ANTHROPIC_MAX_BREAKPOINTS",
    "DEFAULT_MAX_OUTPUT_TOKENS",
    "STRICT_KEYWORDS",
    "THINKING_TYPES",
    "TRAIN_CLOSED",
    "WIRE_FORMATS",
    "data_url",
    "prompt_cache_key",
    "strict_schema",
    "to_anthropic",
    "to_chat_completions",
    "to_responses",
]
