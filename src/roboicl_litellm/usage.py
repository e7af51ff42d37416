"""Provider usage blocks → one ``roboicl_core.types.Usage``.

What each wire format reports (as litellm hands it back):

* Chat Completions (OpenAI, Gemini, vLLM, and Anthropic translated by litellm): ``prompt_tokens``
  is the whole input, cached reads included; ``prompt_tokens_details.cached_tokens`` the cached
  part; Anthropic cache writes arrive as ``cache_creation_input_tokens`` (or
  ``prompt_tokens_details.cache_write_tokens``); ``completion_tokens_details.reasoning_tokens``.
* Responses: ``input_tokens`` (whole input), ``input_tokens_details.cached_tokens``,
  ``output_tokens``, ``output_tokens_details.reasoning_tokens``.
* Anthropic Messages (native): ``input_tokens`` is only the *uncached* part; cache reads and writes
  are separate counts that must be added back to get the whole input.

``Usage.input_tokens`` is always the whole input, so ``cached_input_tokens / input_tokens`` is the
realised cache hit rate on every provider.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from roboicl_core.types import Usage


def _int(value: Any) -> int:
    if isinstance(value, bool) or value is None:
        return 0
    try:
        return max(0, int(value))
    except (TypeError, ValueError):
        return 0


def _get(d: Any, *path: str) -> Any:
    for key in path:
        if not isinstance(d, Mapping):
            return None
        d = d.get(key)
    return d


def _first(d: Mapping[str, Any], *paths: tuple[str, ...]) -> int:
    for p in paths:
        v = _get(d, *p)
        if v is not None:
            return _int(v)
    return 0


def normalise_usage(usage: Mapping[str, Any] | None, *, latency_s: float = 0.0,
                    cost_usd: float | None = None, failed_attempts: int = 0) -> Usage:
    """One successful call's accounting from a provider usage block (any of the three shapes)."""
    u = dict(usage or {})
    if "prompt_tokens" in u or "completion_tokens" in u:
        input_tokens = _int(u.get("prompt_tokens"))
        cached = _first(u, ("prompt_tokens_details", "cached_tokens"), ("cache_read_input_tokens",))
        write = _first(u, ("cache_creation_input_tokens",),
                       ("prompt_tokens_details", "cache_write_tokens"),
                       ("prompt_tokens_details", "cache_creation_tokens"))
        output = _int(u.get("completion_tokens"))
        reasoning = _first(u, ("completion_tokens_details", "reasoning_tokens"))
    elif "cache_read_input_tokens" in u or "cache_creation_input_tokens" in u:
        # Native Anthropic: the three input counts are disjoint.
        cached = _int(u.get("cache_read_input_tokens"))
        write = _int(u.get("cache_creation_input_tokens"))
        input_tokens = _int(u.get("input_tokens")) + cached + write
        output = _int(u.get("output_tokens"))
        reasoning = 0
    else:
        input_tokens = _int(u.get("input_tokens"))
        cached = _first(u, ("input_tokens_details", "cached_tokens"))
        write = _first(u, ("input_tokens_details", "cache_write_tokens"),
                       ("input_tokens_details", "cache_creation_tokens"),
                       ("cache_write_tokens",))
        output = _int(u.get("output_tokens"))
        reasoning = _first(u, ("output_tokens_details", "reasoning_tokens"))
    return Usage(
        input_tokens=input_tokens,
        cached_input_tokens=min(cached, input_tokens) if input_tokens else cached,
        cache_write_tokens=write,
        output_tokens=output,
        reasoning_tokens=reasoning,
        latency_s=float(latency_s),
        cost_usd=float(cost_usd) if isinstance(cost_usd, (int, float)) and not isinstance(cost_usd, bool) else None,
        calls=1,
        failed_attempts=int(failed_attempts),
    )


def failed_usage(failed_attempts: int, latency_s: float) -> Usage:
    """Accounting for a decision that produced no reply (all attempts failed)."""
    return Usage(latency_s=float(latency_s), calls=0, failed_attempts=int(failed_attempts))
