"""Bounded retries of provider calls, each attempt under a wall-clock deadline.

The policy (the reference harness's retry rules): a transient fault (:func:`.faults.classify`) is
retried, waiting ``Retry-After`` (capped at 60 s) when the provider sends one, else
``min(2^(n-1), 8)`` s after the n-th failed attempt; a deterministic one fails at once.

An attempt has a wall-clock deadline (``model.timeout_s``) whatever the server does: an SDK's
timeouts bound each read, so a provider that sends one byte every 0.2 s never trips them. The attempt
runs on a worker thread that is abandoned at the deadline (see :func:`within_deadline`) and the
attempt counts as a ``timeout``, retried like any other.
"""

from __future__ import annotations

import contextvars
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from .faults import FIXES, Fault, ProviderConfigError, ProviderError, classify

T = TypeVar("T")

MAX_RETRY_AFTER_S = 60.0
MAX_BACKOFF_S = 8.0


@dataclass(frozen=True)
class RetryPolicy:
    """Bounded retries: at most ``max_attempts`` requests per decision."""

    max_attempts: int = 3
    max_retry_after_s: float = MAX_RETRY_AFTER_S
    max_backoff_s: float = MAX_BACKOFF_S

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ProviderConfigError(f"model.max_attempts={self.max_attempts} is not valid; use 1 or more.")

    def delay(self, failed_attempt: int, fault: Fault) -> float:
        """Seconds to wait after the ``failed_attempt``-th failure (1-based)."""
        if fault.retry_after_s is not None:
            return min(fault.retry_after_s, self.max_retry_after_s)
        return float(min(2 ** (failed_attempt - 1), self.max_backoff_s))


@dataclass
class Attempts:
    """What happened on the way to a result: the faults seen and the time spent waiting."""

    faults: list[Fault]
    waited_s: float = 0.0

    @property
    def failed(self) -> int:
        return len(self.faults)


class AttemptTimeout(TimeoutError):
    """An attempt that had not returned a reply by its deadline (classified as a ``timeout``)."""


def within_deadline(fn: Callable[[], T], seconds: float) -> T:
    """``fn()``, or :class:`AttemptTimeout` once it has run ``seconds`` without returning.

    ``fn`` runs on a daemon thread in a copy of the caller's context. At the deadline the thread is
    abandoned, not stopped (Python cannot interrupt a blocking read): it ends by itself when the
    transfer does or the server falls silent for a read timeout, and its result is dropped.
    """
    done = threading.Event()
    outcome: list[tuple[bool, Any]] = []
    context = contextvars.copy_context()

    def attempt() -> None:
        try:
            outcome.append((True, context.run(fn)))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller, who re-raises it
            outcome.append((False, exc))
        finally:
            done.set()

    threading.Thread(target=attempt, name="roboicl-provider-attempt", daemon=True).start()
    if not done.wait(seconds):
        raise AttemptTimeout(f"no complete reply within {seconds:g} s (model.timeout_s)")
    ok, value = outcome[0]
    if ok:
        return value  # type: ignore[no-any-return]
    raise value


def call_with_retries(fn: Callable[[], T], policy: RetryPolicy,
                      sleep: Callable[[float], None] = time.sleep,
                      describe: str = "the provider", deadline_s: float | None = None) -> tuple[T, Attempts]:
    """``fn()`` under ``policy``; raises :class:`ProviderError` when it cannot produce a result.

    With ``deadline_s``, each attempt that has not returned after that many seconds is abandoned
    and counts as a ``timeout`` fault. Exceptions that are not provider failures (``classify``
    gives ``None``) propagate unchanged: they are bugs, and retrying would hide them.
    """
    attempts = Attempts([])
    for n in range(1, policy.max_attempts + 1):
        try:
            return (fn() if deadline_s is None else within_deadline(fn, deadline_s)), attempts
        except Exception as exc:  # noqa: BLE001 - classified below, unknown ones re-raised
            fault = classify(exc)
            if fault is None:
                raise
            attempts.faults.append(fault)
            if not fault.retryable:
                raise ProviderError(
                    f"{describe} refused the request ({fault.kind}"
                    f"{f', HTTP {fault.status}' if fault.status else ''}): {fault.message}. "
                    f"Not retried because sending it again cannot help: {FIXES.get(fault.kind, '')}.",
                    kind=fault.kind, retryable=False, attempts=n, status=fault.status,
                ) from exc
            if n == policy.max_attempts:
                raise ProviderError(
                    f"{describe} failed {n} time(s) in a row (last: {fault.kind}"
                    f"{f', HTTP {fault.status}' if fault.status else ''}: {fault.message}). "
                    f"Finished episodes are saved; rerun the same command to resume, or raise "
                    f"model.max_attempts / model.timeout_s.",
                    kind=fault.kind, retryable=True, attempts=n, status=fault.status,
                ) from exc
            wait = policy.delay(n, fault)
            attempts.waited_s += wait
            sleep(wait)
    raise AssertionError("unreachable")  # pragma: no cover
