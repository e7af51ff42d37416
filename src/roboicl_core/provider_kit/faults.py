"""What went wrong with a provider call: the fault taxonomy every provider backend shares.

Classification is by duck typing on what provider SDKs raise: the exception's class names along
its MRO and cause chain (the ``openai`` and ``anthropic`` SDKs, ``httpx``, and gateways such as
litellm that subclass them), its ``status_code``, its response headers and its message, so this
module imports none of them.

Rate limits, 408/409, 5xx, timeouts, dropped connections and bodies that do not parse are transient
(retryable, honouring ``Retry-After``; see :mod:`.retries`). Bad requests, authentication,
content-policy refusals, an exhausted quota and unknown models are deterministic: sending the same
request again cannot help. A call that produces no reply raises :class:`ProviderError`, a
:class:`~roboicl_core.contracts.ModelUnavailableError`: the episode cannot continue without a model,
so the error stops the run; finished episodes are already on disk and rerunning the same command
resumes from the next one.
"""

from __future__ import annotations

import email.utils
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

from ..contracts import ModelUnavailableError
from ..secrets import redact_text

# Substrings that turn a 429 (or any error) into a deterministic failure: money, not load.
_QUOTA_MARKERS = ("insufficient_quota", "exceeded your current quota", "quota exceeded",
                  "billing", "credit balance is too low")
_POLICY_MARKERS = ("content_policy", "content policy", "content_filter", "content management policy",
                   "responsibleaipolicyviolation", "safety system")
_CONTEXT_MARKERS = ("context_length_exceeded", "context window", "maximum context length",
                    "prompt is too long")


class ProviderError(ModelUnavailableError):
    """The provider gave no usable reply: retries ran out or the failure is deterministic.

    ``kind`` is the fault class (``rate_limit``, ``server``, ``timeout``, ``connection``,
    ``bad_response``, ``bad_request``, ``auth``, ``quota``, ``content_policy``,
    ``context_window``, ``not_found``); ``attempts`` how many requests were sent; ``usage`` the
    accounting of those attempts (a ``roboicl_core.types.Usage``) when known.
    """

    def __init__(self, message: str, *, kind: str, retryable: bool, attempts: int,
                 status: int | None = None, usage: Any = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.retryable = retryable
        self.attempts = attempts
        self.status = status
        self.usage = usage

    def __reduce__(self) -> tuple[Any, ...]:  # keyword-only fields survive pickling (errors of worker processes)
        return (_rebuild_provider_error, (type(self), str(self), dict(self.__dict__)))


def _rebuild_provider_error(cls: type[ProviderError], message: str, state: dict[str, Any]) -> ProviderError:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class ProviderConfigError(ValueError):
    """A backend configuration that cannot work (missing key, bad knob); raised at construction."""


@dataclass(frozen=True)
class Fault:
    """One failed attempt, classified."""

    kind: str
    retryable: bool
    status: int | None = None
    retry_after_s: float | None = None
    message: str = ""


_RETRYABLE_KINDS = {"rate_limit", "server", "timeout", "connection", "bad_response"}

#: What Python's JSON decoder says about act arguments it cannot turn into numbers and lists.
_UNDECODABLE_ARGUMENT_MARKERS = ("maximum recursion depth", "recursionerror", "exceeds the limit",
                                 "integer string conversion")  # matched against lower-cased text

# What each deterministic failure asks the user to do.
FIXES = {
    "undecodable_reply": "the model's act arguments could not be decoded; the model is told why",
    "auth": "check the API key (model.api_key_env or the provider's usual variable) and its permissions",
    "quota": "the account's quota or credit is exhausted; add credit or switch model.name",
    "content_policy": "the provider refused the content; inspect the last request in the run directory",
    "context_window": "the request is longer than the model's context; lower shots, memory_slots or image_cap",
    "not_found": "the model or endpoint does not exist; check model.name and model.api_base",
    "bad_request": "the provider rejected the request; check model.name, model.api_mode and the options",
}


def _text(exc: BaseException) -> str:
    parts = [str(exc)]
    body = getattr(exc, "body", None)
    if body is not None:
        try:
            parts.append(json.dumps(body, default=str))
        except (TypeError, ValueError):
            parts.append(str(body))
    for attr in ("code", "type"):
        v = getattr(exc, attr, None)
        if isinstance(v, str):
            parts.append(v)
    return " ".join(parts).lower()


def _mro_names(exc: BaseException) -> set[str]:
    return {c.__name__ for c in type(exc).__mro__}


def _cause_names(exc: BaseException) -> set[str]:
    """Class names along the ``__cause__``/``__context__`` chain (litellm wraps transport errors)."""
    names: set[str] = set()
    seen: set[int] = set()
    e = exc.__cause__ or exc.__context__
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        names |= _mro_names(e)
        e = e.__cause__ or e.__context__
    return names


_CONNECTION_NAMES = {"APIConnectionError", "ConnectionError", "ConnectError", "ReadError", "WriteError",
                     "RemoteProtocolError", "NetworkError", "ProtocolError", "IncompleteRead"}
_DECODE_NAMES = {"JSONDecodeError", "APIResponseValidationError"}
# litellm reports a dropped connection or an unparsable body as a 500 with these words.
_CONNECTION_MARKERS = ("connection error", "connection reset", "server disconnected", "remote end closed")
_DECODE_MARKERS = ("unterminated string", "expecting value", "expecting ',' delimiter", "jsondecodeerror")


def _headers(exc: BaseException) -> Mapping[str, str] | None:
    for attr in ("litellm_response_headers", "headers"):
        h = getattr(exc, attr, None)
        if h:
            return cast(Mapping[str, str], h)
    response = getattr(exc, "response", None)
    h = getattr(response, "headers", None)
    return cast(Mapping[str, str], h) if h else None


def retry_after_seconds(headers: Mapping[str, str] | None, now: float | None = None) -> float | None:
    """Seconds the provider asked us to wait (``retry-after-ms``, ``Retry-After`` seconds or date)."""
    if not headers:
        return None
    lower = {str(k).lower(): v for k, v in dict(headers).items()}
    ms = lower.get("retry-after-ms")
    if ms is not None:
        try:
            return max(0.0, float(ms) / 1000.0)
        except ValueError:
            pass
    value = lower.get("retry-after")
    if value is None:
        return None
    value = str(value).strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when is None:
        return None
    return max(0.0, when.timestamp() - (time.time() if now is None else now))


def classify(exc: BaseException) -> Fault | None:
    """The fault an exception stands for, or ``None`` when it is not a provider failure (a bug)."""
    names = _mro_names(exc)
    text = _text(exc)
    status = getattr(exc, "status_code", None)
    status = status if isinstance(status, int) else None
    message = str(exc).strip().splitlines()[0][:300] if str(exc).strip() else type(exc).__name__
    # Some providers and proxies echo the key they refused; the message goes to the console and files.
    message = redact_text(message)
    wait = retry_after_seconds(_headers(exc))

    def fault(kind: str) -> Fault:
        return Fault(kind, kind in _RETRYABLE_KINDS, status, wait if kind in _RETRYABLE_KINDS else None,
                     message)

    # The model's own output that litellm could not decode (a number of thousands of digits, lists
    # nested thousands deep): the model's fault, reported to it, never resent (it is billed again).
    if "invalid response object" in text and any(m in text for m in _UNDECODABLE_ARGUMENT_MARKERS):
        return fault("undecodable_reply")
    # Deterministic refusals first: some arrive as 429 (quota) or under a retryable class name.
    if any(m in text for m in _QUOTA_MARKERS):
        return fault("quota")
    if "ContentPolicyViolationError" in names or any(m in text for m in _POLICY_MARKERS):
        return fault("content_policy")
    if "ContextWindowExceededError" in names or any(m in text for m in _CONTEXT_MARKERS):
        return fault("context_window")
    if names & {"AuthenticationError", "PermissionDeniedError"} or status in (401, 403):
        return fault("auth")
    if names & {"Timeout", "APITimeoutError", "TimeoutError", "ReadTimeout", "ConnectTimeout",
                "WriteTimeout", "PoolTimeout", "TimeoutException"} or status == 408:
        return fault("timeout")
    if "RateLimitError" in names or status == 429:
        return fault("rate_limit")
    if names & {"NotFoundError"} or status == 404:
        return fault("not_found")
    if names & _CONNECTION_NAMES:
        return fault("connection")
    if names & _DECODE_NAMES:
        return fault("bad_response")
    if status is not None and (status >= 500 or status == 409):
        causes = _cause_names(exc)
        if causes & _CONNECTION_NAMES or any(m in text for m in _CONNECTION_MARKERS):
            return fault("connection")
        if causes & _DECODE_NAMES or any(m in text for m in _DECODE_MARKERS):
            return fault("bad_response")
        return fault("server")
    if names & {"BadRequestError", "UnprocessableEntityError", "UnsupportedParamsError"} or (
        status is not None and 400 <= status < 500
    ):
        return fault("bad_request")
    if names & {"InternalServerError", "ServiceUnavailableError", "BadGatewayError", "APIError"}:
        return fault("server")
    return None
