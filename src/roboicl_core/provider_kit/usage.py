"""Provider usage blocks → one ``roboicl_core.types.Usage``, with figures no provider should report caught.

What each wire format reports (as its API, or a gateway such as litellm, hands it back):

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

**Invalid usage.** A figure (a count whose name ends in ``tokens`` or ``TokenCount``, or ``cost``) is
valid when it is a JSON number (not a string or a boolean), finite and not negative, a whole number
when it counts tokens, and at most :data:`MAX_TOKENS` tokens or :data:`MAX_COST_USD` dollars for the
call. A provider that reports anything else is not believed, but its reply is kept and its act runs.
What is counted instead errs high, so ``budget.max_input_tokens``, ``budget.max_cost_usd`` and
``budget.run_max_cost_usd`` still bind:

* an invalid input count: the request's own estimate (``Request.estimated_tokens``), or what the
  backend made of the block where that is larger;
* an invalid output count: the most the model could have written (``model.max_output_tokens``, else
  the backend's output limit for the model, else one token per character of the reply);
* an invalid cached, cache-write or reasoning count: 0 (no discount is claimed);
* the cost, once any figure is invalid (the provider's own, or the one the backend derived from the
  others): the backend's price (:class:`Fallback`) for the counted input and output tokens, all input
  at the uncached rate; unknown (``None``) where it has no price for the model, as for any unpriced
  call.

``Usage.note`` names the invalid figures and what was counted; it reaches the reply record
(``replies/NNNN.json``), never the model. A client that parses the reply body may reject some
invalid figures and the reply with them (litellm does: NaN, infinity, a string or a fraction in Chat
Completions, NaN in Anthropic Messages), so :func:`screen_reply` can read the body first, set each
invalid figure to 0 and report it; :func:`normalise_usage` then counts those figures as above.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from ..types import Usage

#: The most tokens one figure may count: five times the largest context window on offer.
MAX_TOKENS = 10_000_000
#: The most US dollars one call may cost.
MAX_COST_USD = 1_000.0

#: An invalid figure: where it stood in the usage block (``prompt_tokens_details.cached_tokens``;
#: ``""`` for a usage block that is not an object) and what the provider sent.
Invalid = tuple[str, Any]


def valid_figure(value: Any, *, cost: bool = False) -> bool:
    """Whether a provider's usage figure can be believed (``None``, a figure left out, can)."""
    if value is None:
        return True
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    limit = MAX_COST_USD if cost else MAX_TOKENS
    if isinstance(value, int):  # an int of thousands of digits has no float: compare it as it is
        return 0 <= value <= limit
    return math.isfinite(value) and 0.0 <= value <= limit and (cost or value.is_integer())


def _is_figure(key: str) -> bool:
    k = key.lower()
    return k.endswith(("tokens", "tokencount")) or k == "cost"


def _screen_block(block: Any, where: str, found: list[Invalid]) -> Any:
    if block is None:
        return None
    if not isinstance(block, dict):
        found.append((where, block))
        return {}
    for key, value in block.items():
        path = f"{where}.{key}" if where else key
        if isinstance(value, dict):
            _screen_block(value, path, found)
        elif _is_figure(key) and not valid_figure(value, cost=key == "cost"):
            found.append((path, value))
            block[key] = 0
    return block


def screen_reply(body: bytes) -> tuple[bytes, list[Invalid]]:
    """A provider's JSON reply with every invalid usage figure set to 0, and the figures it had.

    Anything that is not a JSON object comes back unchanged (the client reports it as it always has).
    """
    try:
        data = json.loads(body)
    except (ValueError, RecursionError):
        return body, []
    if not isinstance(data, dict):
        return body, []
    found: list[Invalid] = []
    for key in ("usage", "usageMetadata"):  # every wire format's name for it (Gemini's last)
        if key in data:
            try:
                data[key] = _screen_block(data[key], "", found)
            except RecursionError:
                found.append(("", "(nested too deep)"))
                data[key] = {}
    if not found:
        return body, []
    return json.dumps(data).encode(), found


def _no_price(input_tokens: int, output_tokens: int) -> float | None:
    return None


@dataclass(frozen=True)
class Fallback:
    """What one call counts in place of an invalid figure (the backend fills it in per call)."""

    input_tokens: int = 0
    """The request's own estimate of its input tokens."""
    output_tokens: int = 0
    """The most the model could have written."""
    price: Callable[[int, int], float | None] = _no_price
    """US dollars for (input, output) tokens at the uncached rate; ``None`` where unknown."""
    price_source: str = "the backend"
    """Whose price ``price`` is, as the usage note names it (``litellm``)."""


#: Which ``Usage`` count an invalid figure stood for, by words in its path (first match wins).
_FIELDS = (("cached", ("cache_read", "cached")), ("write", ("cache_creation", "cache_write")),
           ("reasoning", ("reasoning", "thoughts")), ("cost", ("cost",)),
           ("output", ("completion", "output", "candidates")), ("input", ("prompt", "input")))


def _fields(invalid: Iterable[Invalid]) -> set[str]:
    out: set[str] = set()
    for path, _ in invalid:
        p = path.lower()
        if not p:  # the whole block
            return {name for name, _ in _FIELDS}
        out.update(next(([name] for name, marks in _FIELDS if any(m in p for m in marks)), []))
    return out


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:39] + "…"


class _Reader:
    """Reads counts from a usage block, keeping every invalid one it meets (read as 0)."""

    def __init__(self, usage: Mapping[str, Any], invalid: list[Invalid]) -> None:
        self.usage = usage
        self.invalid = invalid

    def first(self, *paths: tuple[str, ...]) -> int:
        for path in paths:
            d: Any = self.usage
            for key in path:
                d = d.get(key) if isinstance(d, Mapping) else None
            if d is not None:
                if valid_figure(d):
                    return int(d)
                self.invalid.append((".".join(path), d))
                return 0
        return 0

    def get(self, key: str) -> int:
        return self.first((key,))


def normalise_usage(usage: Mapping[str, Any] | None, *, latency_s: float = 0.0,
                    cost_usd: float | None = None, failed_attempts: int = 0,
                    invalid: Iterable[Invalid] = (), fallback: Fallback | None = None) -> Usage:
    """One successful call's accounting from a provider usage block (any of the three shapes).

    ``invalid``: figures :func:`screen_reply` already took out of the reply; ``fallback``: what to
    count in place of invalid figures (without it: 0 tokens and an unknown cost).
    """
    bad = list(invalid)
    if usage is not None and not isinstance(usage, Mapping):
        bad.append(("", usage))
    u = _Reader(usage if isinstance(usage, Mapping) else {}, bad)
    if "prompt_tokens" in u.usage or "completion_tokens" in u.usage:
        input_tokens = u.get("prompt_tokens")
        cached = u.first(("prompt_tokens_details", "cached_tokens"), ("cache_read_input_tokens",))
        write = u.first(("cache_creation_input_tokens",),
                        ("prompt_tokens_details", "cache_write_tokens"),
                        ("prompt_tokens_details", "cache_creation_tokens"))
        output = u.get("completion_tokens")
        reasoning = u.first(("completion_tokens_details", "reasoning_tokens"))
    elif "cache_read_input_tokens" in u.usage or "cache_creation_input_tokens" in u.usage:
        # Native Anthropic: the three input counts are disjoint.
        cached = u.get("cache_read_input_tokens")
        write = u.get("cache_creation_input_tokens")
        input_tokens = u.get("input_tokens") + cached + write
        output = u.get("output_tokens")
        reasoning = 0
    else:
        input_tokens = u.get("input_tokens")
        cached = u.first(("input_tokens_details", "cached_tokens"))
        write = u.first(("input_tokens_details", "cache_write_tokens"),
                        ("input_tokens_details", "cache_creation_tokens"),
                        ("cache_write_tokens",))
        output = u.get("output_tokens")
        reasoning = u.first(("output_tokens_details", "reasoning_tokens"))
    cost = float(cost_usd) if cost_usd is not None and valid_figure(cost_usd, cost=True) else None
    if cost_usd is not None and cost is None:
        bad.append(("cost", cost_usd))
    note = None
    if bad:
        fb = fallback or Fallback()
        wrong = _fields(bad)
        if "input" in wrong:
            input_tokens = max(input_tokens, fb.input_tokens)
        if "output" in wrong:
            output = max(output, fb.output_tokens)
        cached = 0 if "cached" in wrong else cached
        write = 0 if "write" in wrong else write
        reasoning = 0 if "reasoning" in wrong else reasoning
        price = fb.price(input_tokens, output)
        cost = float(price) if price is not None and valid_figure(price, cost=True) else None
        what = ", ".join(f"{path or 'usage'}={_shown(value)}" for path, value in bad)
        priced = (f"an unknown cost ({fb.price_source} has no price for the model)" if cost is None
                  else f"${cost:.6f} ({fb.price_source}'s price, all input uncached)")
        note = (f"invalid provider usage ({what}): counted as {input_tokens} input tokens "
                f"({min(cached, input_tokens)} cached), {output} output tokens and {priced}")
    return Usage(
        input_tokens=input_tokens,
        cached_input_tokens=min(cached, input_tokens) if input_tokens else cached,
        cache_write_tokens=write,
        output_tokens=output,
        reasoning_tokens=reasoning,
        latency_s=float(latency_s),
        cost_usd=cost,
        calls=1,
        failed_attempts=int(failed_attempts),
        note=note,
    )


def failed_usage(failed_attempts: int, latency_s: float) -> Usage:
    """Accounting for a decision that produced no reply (all attempts failed)."""
    return Usage(latency_s=float(latency_s), calls=0, failed_attempts=int(failed_attempts))
