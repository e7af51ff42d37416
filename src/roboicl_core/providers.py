"""Wire formats: a provider-neutral ``Request`` as OpenAI Chat Completions, OpenAI Responses or
Anthropic Messages payloads (plain JSON-able dicts; no SDK, no network).

All three force the one ``act`` tool and forbid parallel calls. Images go as base64 JPEG data.
Cache marks become ``cache_control: {"type": "ephemeral"}`` on Anthropic (at most 4 blocks: the
last 4 marks are kept, since a later breakpoint also covers everything before it); OpenAI caches
prefixes implicitly, so Responses gets a ``prompt_cache_key`` derived from the stable prefix hash.

``prefix_is_stable`` checks the property the cache depends on: two consecutive requests share a
byte-identical prefix up to the earlier request's last cache mark.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .grammar import ImagePart, TextPart, ToolCall, ToolResult, UserMessage
from .requests import Request, message_bytes

#: Anthropic accepts at most this many cache_control breakpoints per request.
ANTHROPIC_MAX_BREAKPOINTS = 4
DEFAULT_MAX_OUTPUT_TOKENS = 16384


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


# --------------------------------------------------------------------------------------------------
# OpenAI Chat Completions
# --------------------------------------------------------------------------------------------------


def to_chat_completions(
    request: Request,
    model: str,
    *,
    cache_control: bool = False,
    max_breakpoints: int = ANTHROPIC_MAX_BREAKPOINTS,
    **extra: Any,
) -> dict[str, Any]:
    """Chat Completions payload: system + user/assistant(tool_calls)/tool messages.

    ``cache_control=True`` adds Anthropic-style ``cache_control`` to the last marked text parts
    (litellm passes it through to Anthropic); OpenAI itself needs no marks.
    """
    kept = _kept_marks(request, max_breakpoints) if cache_control else set()
    messages: list[dict[str, Any]] = [{"role": "system", "content": request.instructions}]
    for i, m in enumerate(request.messages):
        if isinstance(m, UserMessage):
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
            messages.append(
                {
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
            )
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
                    "parameters": tool["parameters"],
                    "strict": bool(tool.get("strict", True)),
                },
            }
        ],
        "tool_choice": {"type": "function", "function": {"name": tool["name"]}},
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
    **extra: Any,
) -> dict[str, Any]:
    """Responses payload: ``input`` items (messages, function_call, function_call_output).

    ``cache_breakpoints=True`` writes ``prompt_cache_breakpoint: {"mode": "explicit"}`` on marked
    text parts, the gateway extension the reference harness used; standard OpenAI rejects
    unknown fields, so it is off by default.
    """
    items: list[dict[str, Any]] = []
    for m in request.messages:
        if isinstance(m, UserMessage):
            content = []
            for p in m.parts:
                if isinstance(p, TextPart):
                    block: dict[str, Any] = {"type": "input_text", "text": p.text}
                    if cache_breakpoints and p.cache_mark:
                        block["prompt_cache_breakpoint"] = {"mode": "explicit"}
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
                "parameters": tool["parameters"],
                "strict": bool(tool.get("strict", True)),
            }
        ],
        "input": items,
        "tool_choice": {"type": "function", "name": tool["name"]},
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
    **extra: Any,
) -> dict[str, Any]:
    """Messages payload: tool_use / tool_result blocks, ``cache_control`` on the last 4 marks.

    Consecutive user-side items (tool results, observations, gaps) form one user turn with the
    tool results first, as the Messages API requires after a ``tool_use`` turn.
    """
    kept = _kept_marks(request, max_breakpoints)
    turns: list[dict[str, Any]] = []

    def user_blocks() -> list[dict[str, Any]]:
        if not turns or turns[-1]["role"] != "user":
            turns.append({"role": "user", "content": []})
        content: list[dict[str, Any]] = turns[-1]["content"]
        return content

    for i, m in enumerate(request.messages):
        if isinstance(m, UserMessage):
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
            content = _reasoning_items(m, ("thinking", "redacted_thinking"))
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
        "tool_choice": {"type": "tool", "name": tool["name"], "disable_parallel_tool_use": True},
        "messages": turns,
    }
    payload.update(extra)
    return payload


WIRE_FORMATS = {
    "chat_completions": to_chat_completions,
    "responses": to_responses,
    "anthropic": to_anthropic,
}

# --------------------------------------------------------------------------------------------------
# Prefix stability and cache estimates
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PrefixReport:
    """Whether the next request repeats the previous one byte for byte up to its last cache mark."""

    stable: bool
    compared: int
    """Messages compared (``prev.stable_length``)."""
    first_difference: int | None = None
    """Index of the first differing message (``-1``: instructions, tool or prefix hash)."""
    detail: str = ""

    def __bool__(self) -> bool:
        return self.stable


def prefix_is_stable(prev_request: Request, next_request: Request) -> PrefixReport:
    """Compare two consecutive requests' serialised messages up to the earlier one's last mark."""
    prev, nxt = prev_request, next_request
    if prev.instructions != nxt.instructions or prev.tool != nxt.tool:
        return PrefixReport(False, 0, -1, "instructions or tool changed")
    if prev.stable_prefix_hash != nxt.stable_prefix_hash:
        return PrefixReport(False, 0, -1, "stable prefix hash changed")
    n = prev.stable_length
    if len(nxt.messages) < n:
        return PrefixReport(False, n, len(nxt.messages), f"next request has {len(nxt.messages)} messages, fewer than {n}")
    for i in range(n):
        a, b = prev.messages[i], nxt.messages[i]
        if a is b:
            continue
        if message_bytes(a) != message_bytes(b):
            return PrefixReport(False, n, i, f"message {i} differs ({type(a).__name__} vs {type(b).__name__})")
    return PrefixReport(True, n, None, f"{n} messages identical")


def estimate_tokens(request: Request) -> int:
    """Estimated input tokens: text bytes / 4 plus ``width·height/750`` per image."""
    return request.token_estimate()[1]


def cacheable_share(request: Request) -> float:
    """Estimated share of input tokens inside the marked stable prefix (instructions and tool included)."""
    return request.cacheable_share


__all__ = [
    "ANTHROPIC_MAX_BREAKPOINTS",
    "PrefixReport",
    "WIRE_FORMATS",
    "cacheable_share",
    "data_url",
    "estimate_tokens",
    "prefix_is_stable",
    "prompt_cache_key",
    "to_anthropic",
    "to_chat_completions",
    "to_responses",
]
