"""Provider rate limits shared by every process of one run (``model.max_requests_per_minute``, ...).

With ``concurrency`` above 1 several worker processes call the same provider; each would respect
a per-process limit and together exceed the account's. ``SharedRateLimit`` keeps the requests sent
in the last minute (their times and input tokens) in one small file in the run directory, guarded
by an exclusive ``fcntl`` lock, so all workers of the run draw on one budget. ``acquire`` blocks
until a request of ``tokens`` input tokens fits both limits, then records it. A provider's 429s
are still retried by the backend; this keeps them rare.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from .artifacts import atomic_write_text


class SharedRateLimit:
    """At most ``requests`` calls and ``tokens`` input tokens per ``window_s`` seconds, across processes."""

    def __init__(self, path: str | os.PathLike[str], requests: int | None = None, tokens: int | None = None,
                 window_s: float = 60.0, clock: Callable[[], float] = time.time,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        for name, value in (("max_requests_per_minute", requests), ("max_tokens_per_minute", tokens)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"model.{name}={value!r} is not valid; use null (no limit) or an integer >= 1.")
        self.path = Path(path)
        self.requests, self.tokens, self.window_s = requests, tokens, float(window_s)
        self.clock, self.sleep = clock, sleep
        self.waited_s = 0.0

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path.with_name(self.path.name + ".lock"), "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def _read(self) -> list[list[float]]:
        try:
            sent = json.loads(self.path.read_text())
        except (OSError, ValueError):
            sent = []
        return [s for s in sent if isinstance(s, list) and len(s) == 2]

    def acquire(self, tokens: int = 0) -> float:
        """Wait until a request of ``tokens`` input tokens fits, record it; returns the seconds waited."""
        if self.requests is None and self.tokens is None:
            return 0.0
        waited = wait_for_room(self._take, tokens, self.tokens, self.sleep)
        self.waited_s += waited
        return waited

    def _take(self, tokens: int) -> float | None:
        with self._locked():
            now = self.clock()
            sent = self._read()
            pause = window_take(sent, now, tokens, self.requests, self.tokens, self.window_s)
            if pause is None:
                atomic_write_text(self.path, json.dumps(sent), durable=False)
            return pause


def wait_for_room(take: Callable[[int], float | None], tokens: int, token_cap: int | None,
                  sleep: Callable[[float], None]) -> float:
    """Call ``take(tokens)`` until it records the request, sleeping the pause it names; the seconds waited.

    A request above the whole token budget counts as the budget: it still goes, alone in its window.
    """
    tokens = int(tokens) if token_cap is None else min(int(tokens), token_cap)
    waited = 0.0
    while (pause := take(tokens)) is not None:
        sleep(pause)
        waited += pause
    return waited


def window_take(sent: list[list[float]], now: float, tokens: int, requests: int | None,
                token_cap: int | None, window_s: float) -> float | None:
    """Drop from ``sent`` (in place) what left the window; record the request and return ``None`` when it
    fits, else the seconds to wait (``window_pause``)."""
    sent[:] = [s for s in sent if now - s[0] < window_s]
    pause = window_pause(sent, now, tokens, requests, token_cap, window_s)
    if pause is None:
        sent.append([now, tokens])
    return pause


def window_pause(sent: list[list[float]], now: float, tokens: int, requests: int | None,
                 token_cap: int | None, window_s: float) -> float | None:
    """``None`` when one more request of ``tokens`` fits the window ``sent`` (``[time, tokens]`` pairs
    younger than ``window_s``); else the seconds until the earliest of them leaves it."""
    fits = ((requests is None or len(sent) + 1 <= requests)
            and (token_cap is None or sum(s[1] for s in sent) + tokens <= token_cap))
    if fits:
        return None
    return max(0.01, sent[0][0] + window_s - now) if sent else 0.01

__all__ = ["SharedRateLimit", "wait_for_room", "window_pause", "window_take"]
