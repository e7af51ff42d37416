"""The provider kit: what a model backend for a hosted or local VLM is built from, SDK-free.

A backend turns a provider-neutral :class:`~roboicl_core.requests.Request` into one provider call and
the reply into a :class:`~roboicl_core.types.ModelReply`. Everything in that except the call itself
is here, shared by the built-in ``litellm`` backend, the ``jev_llm`` gate and any other provider:

* :mod:`.wire` — request encoders: ``to_chat_completions``, ``to_responses``, ``to_anthropic``
  (cache marks, reasoning replay, the TRAIN-closing turn), ``strict_schema``, ``prompt_cache_key``;
* :mod:`.replies` — reply parsing: ``parse_chat_reply`` / ``parse_responses_reply`` (exactly one
  ``act`` call, else the reason the model reads), ``answer_text``, ``response_json``;
* :mod:`.faults` — the fault taxonomy: ``classify`` an exception into a ``Fault``,
  ``ProviderError`` (no reply: the run stops), ``ProviderConfigError`` (refused at construction);
* :mod:`.retries` — ``call_with_retries`` under a ``RetryPolicy``, each attempt ``within_deadline``;
* :mod:`.usage` — ``normalise_usage`` (any of the three usage shapes, untrusted figures counted
  conservatively), ``screen_reply``, ``failed_usage``.

The kit imports no provider SDK and opens no connection: a backend brings its own client.
"""

from __future__ import annotations

from .faults import FIXES, Fault, ProviderConfigError, ProviderError, classify, retry_after_seconds
from .replies import (
    ONE_CALL,
    UNDECODABLE_ARGUMENTS,
    answer_text,
    parse_chat_reply,
    parse_responses_reply,
    response_json,
    snippet,
)
from .retries import Attempts, AttemptTimeout, RetryPolicy, call_with_retries, within_deadline
from .usage import Fallback, Invalid, failed_usage, normalise_usage, screen_reply, valid_figure
from .wire import (
    ANTHROPIC_MAX_BREAKPOINTS,
    STRICT_KEYWORDS,
    TRAIN_CLOSED,
    WIRE_FORMATS,
    data_url,
    prompt_cache_key,
    strict_schema,
    to_anthropic,
    to_chat_completions,
    to_responses,
)

__all__ = [
    "ANTHROPIC_MAX_BREAKPOINTS", "FIXES", "ONE_CALL", "STRICT_KEYWORDS", "TRAIN_CLOSED", "UNDECODABLE_ARGUMENTS",
    "WIRE_FORMATS", "AttemptTimeout", "Attempts", "Fallback", "Fault", "Invalid", "ProviderConfigError",
    "ProviderError", "RetryPolicy", "answer_text", "call_with_retries", "classify", "data_url", "failed_usage",
    "normalise_usage", "parse_chat_reply", "parse_responses_reply", "prompt_cache_key", "response_json",
    "retry_after_seconds", "screen_reply", "snippet", "strict_schema", "to_anthropic", "to_chat_completions",
    "to_responses", "valid_figure", "within_deadline",
]
