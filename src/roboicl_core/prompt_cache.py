"""What a provider's prompt cache can really reuse: the longest prefix already sent.

A provider caches the token prefix of requests it has seen; a new request hits on the longest
prefix it shares, byte for byte, with one of them (within the cache lifetime), counted in the
provider's granularity. OpenAI caches nothing below 1,024 tokens and then in 128-token steps.
Counting the request's own marked prefix as cached (what the cache marks *allow*) overstates the
hit: a marked prefix that changed since the last request is a cache write, not a read.

``PrefixCacheEstimate`` keeps the message fingerprints of the last few requests (the previous
request of the episode and the first calls of earlier episodes: their TRAIN prefix and instructions
are identical, so a real provider hits on them) and answers, for a new request, how many of its
estimated input tokens a provider could serve from cache. Offline models report it as their
``cached_input_tokens`` (marked as an estimate); ``benchmarks`` compare it with provider counters.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from collections.abc import Sequence

from .requests import Request, message_bytes, message_tokens

#: OpenAI's published prompt-caching rule: no hit below 1,024 tokens, then 128-token increments.
MIN_CACHED_TOKENS = 1024
CACHE_STEP_TOKENS = 128
#: Requests remembered (about one episode's previous call plus recent episodes' first calls).
REMEMBERED_REQUESTS = 8


def request_fingerprint(request: Request) -> tuple[tuple[bytes, int], ...]:
    """``(digest, estimated tokens)`` of the instructions + tool head, then of every message."""
    head = (request.instructions + "\x00" + json.dumps(request.tool, sort_keys=True)).encode()
    cacheable, total = request.token_estimate()
    per = [message_tokens(m) for m in request.messages]
    head_tokens = total - sum(per)
    items = [(hashlib.sha256(head).digest(), head_tokens)]
    items += [(hashlib.sha256(message_bytes(m)).digest(), t) for m, t in zip(request.messages, per)]
    return tuple(items)


def shared_prefix_tokens(a: Sequence[tuple[bytes, int]], b: Sequence[tuple[bytes, int]]) -> int:
    """Estimated tokens of the longest run of identical leading items of two fingerprints."""
    shared = 0
    for (da, ta), (db, _) in zip(a, b):
        if da != db:
            break
        shared += ta
    return shared


def provider_granularity(tokens: int, minimum: int = MIN_CACHED_TOKENS, step: int = CACHE_STEP_TOKENS) -> int:
    """Tokens a provider actually serves from cache for a shared prefix of ``tokens``."""
    if tokens < minimum:
        return 0
    return minimum + ((tokens - minimum) // step) * step


class PrefixCacheEstimate:
    """Cached input tokens of each new request against the requests seen before it."""

    def __init__(self, remembered: int = REMEMBERED_REQUESTS, minimum: int = MIN_CACHED_TOKENS,
                 step: int = CACHE_STEP_TOKENS) -> None:
        self._seen: deque[tuple[tuple[bytes, int], ...]] = deque(maxlen=max(1, int(remembered)))
        self.minimum, self.step = int(minimum), int(step)

    def observe(self, request: Request) -> int:
        """Cached tokens a provider could serve for ``request``; then remember it as sent."""
        fingerprint = request_fingerprint(request)
        best = max((shared_prefix_tokens(fingerprint, seen) for seen in self._seen), default=0)
        self._seen.append(fingerprint)
        return provider_granularity(best, self.minimum, self.step)


__all__ = [
    "CACHE_STEP_TOKENS",
    "MIN_CACHED_TOKENS",
    "PrefixCacheEstimate",
    "provider_granularity",
    "request_fingerprint",
    "shared_prefix_tokens",
]
