"""``model=litellm``: any litellm model string as the policy, through one ``act`` tool (not forced for thinking Claude).

The request is rendered, the reply parsed, faults classified and retried and usage normalised by the
core's provider kit (``roboicl_core.provider_kit``); this module holds what is litellm's own: the
import, the provider quirks it maps, the key check and the reply screen. Wire formats:

* ``api_mode=chat`` (default): OpenAI Chat Completions, which litellm translates for every provider.
  Anthropic-family models get ``cache_control`` on the marked text blocks (litellm passes it through
  to ``/v1/messages``); OpenAI and Azure get ``prompt_cache_key = "roboicl-" + hash[:32]``.
* ``api_mode=responses``: OpenAI Responses via ``litellm.responses`` (litellm bridges other
  providers), with the same cache key and, with ``reasoning_effort``, encrypted reasoning items that
  later requests replay. Anthropic-family models get ``cache_control`` on the marked text parts here
  too (litellm's bridge keeps it), OpenAI ``gpt-5.6`` and later the per-block
  ``prompt_cache_breakpoint`` the OpenAI SDK documents for them.

With ``reasoning_effort`` set, each call's reasoning is replayed with that call (thinking blocks,
reasoning items, Gemini thought signatures in the call id), the demonstrations end as a finished
assistant turn, and an Anthropic-family model gets the tool offered rather than forced (see
``roboicl_core.provider_kit.wire``); options Anthropic refuses with thinking (a temperature other than 1,
``max_output_tokens`` at or below the thinking budget) are refused when the model is made.

The reply must hold exactly one ``act`` call whose arguments are a JSON object; anything else is a
``ModelReply`` with ``call=None`` and a reason the model reads in its next request. Transport faults
are retried by the kit (``provider_kit.retries``); when no reply can be had, ``ProviderError`` is raised
and the run stops (finished episodes stay on disk; rerunning resumes).

``model.timeout_s`` is a wall-clock deadline for each attempt (``provider_kit.within_deadline``), not
only the SDK's per-read timeout, which a server trickling its reply never trips.

Usage is normalised by the kit (``provider_kit.usage``) and kept in the reply, never fed to the model;
figures no provider should report (negative, NaN, a string, 10^15 tokens) are counted conservatively
and named in the usage's note, and the reply is kept. ``latency_s`` is
the decision's wall time, failed attempts and back-off included. ``raw`` holds the provider response
as JSON (litellm keeps headers out of it; keys never enter it) plus the faults of failed attempts.
"""

from __future__ import annotations

import contextvars
import json
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

from roboicl_core.contracts import EpisodeInfo
from roboicl_core.provider_kit import (
    UNDECODABLE_ARGUMENTS,
    Fallback,
    Invalid,
    ProviderConfigError,
    ProviderError,
    RetryPolicy,
    call_with_retries,
    failed_usage,
    normalise_usage,
    parse_chat_reply,
    parse_responses_reply,
    prompt_cache_key,
    response_json,
    screen_reply,
    snippet,
    to_chat_completions,
    to_responses,
)
from roboicl_core.types import ModelReply

API_MODES = ("chat", "responses")
REASONING_EFFORTS = ("minimal", "low", "medium", "high", "xhigh", "max")

#: Providers that serve a model without any key (local servers).
NO_KEY_PROVIDERS = frozenset({
    "ollama", "ollama_chat", "hosted_vllm", "vllm", "lm_studio", "llamafile", "openai_like", "xinference",
})
#: Providers whose APIs accept ``prompt_cache_key`` (others reject the unknown parameter).
CACHE_KEY_PROVIDERS = frozenset({"openai", "azure"})
#: The first OpenAI model (major, minor) with per-block ``prompt_cache_breakpoint`` (the OpenAI SDK's
#: ``PromptCacheOptions``: "Supported for gpt-5.6 and later models").
FIRST_BREAKPOINT_MODEL = (5, 6)

_LITELLM: Any = None

#: The invalid usage figures taken out of the replies of the attempt running in this context;
#: ``None`` outside an attempt, where replies pass through untouched.
_SCREENED: contextvars.ContextVar[list[Invalid] | None] = contextvars.ContextVar("roboicl_screened",
                                                                                 default=None)


def load_litellm() -> Any:
    """Import litellm once, offline: without the env var it fetches a price map and may SIGABRT at exit."""
    global _LITELLM
    if _LITELLM is None:
        os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
        import litellm

        # The "Give Feedback / Get Help" banner on every exception is noise in a run log.
        litellm.suppress_debug_info = True
        _screen_replies()
        _LITELLM = litellm
    return _LITELLM


def _screen_replies() -> None:
    """Pass each JSON reply of an attempt through the kit's ``screen_reply`` before litellm reads it.

    litellm rejects a reply whose usage holds NaN, infinity or a string (and the act in it is lost)
    and offers no hook before it parses one. Every synchronous provider path (the OpenAI SDK's
    client and litellm's own, through a proxy or not) ends in ``httpx.HTTPTransport``, so the
    screen sits there; outside an attempt of this backend it does nothing.
    """
    import httpx

    send = httpx.HTTPTransport.handle_request
    if getattr(send, "roboicl_screen", False):
        return

    def handle_request(self: httpx.HTTPTransport, request: httpx.Request) -> httpx.Response:
        response = send(self, request)
        screened = _SCREENED.get()
        if screened is None or "json" not in response.headers.get("content-type", ""):
            return response
        body, invalid = screen_reply(response.read())
        screened.extend(invalid)
        # The body is read (and decoded): hand on a fresh response holding it as it now is.
        headers = [(k, v) for k, v in response.headers.raw if k.lower() not in (b"content-length",
                                                                                 b"content-encoding")]
        return httpx.Response(response.status_code, headers=headers, content=body, request=request,
                              extensions=response.extensions)

    handle_request.roboicl_screen = True  # type: ignore[attr-defined]
    httpx.HTTPTransport.handle_request = handle_request  # type: ignore[method-assign]


def missing_keys(model: str, provider: str, api_base: str | None = None) -> list[str]:
    """The environment variables litellm says ``model`` needs and does not find.

    None for a local server (``NO_KEY_PROVIDERS``), a key already set, a base URL given for a
    ``*_API_BASE`` variable, or a model litellm's check does not know (the first call decides).
    """
    if provider in NO_KEY_PROVIDERS:
        return []
    try:
        check = load_litellm().validate_environment(model)
    except Exception:  # noqa: BLE001 - unknown to litellm's checker: let the first call decide
        return []
    if check.get("keys_in_environment"):
        return []
    return [k for k in check.get("missing_keys") or [] if not (api_base and k.upper().endswith("_API_BASE"))]


def _openai_breakpoints(provider: str, model: str) -> bool:
    """OpenAI models that take per-block cache breakpoints (``gpt-5.6`` and later)."""
    name = model.rsplit("/", 1)[-1]
    if provider != "openai" or not name.startswith("gpt-"):
        return False
    major, _, minor = name[4:].split("-", 1)[0].partition(".")
    return major.isdigit() and (minor or "0").isdigit() and (int(major), int(minor or 0)) >= FIRST_BREAKPOINT_MODEL


def _anthropic_family(provider: str, model: str) -> bool:
    """Models that honour Anthropic ``cache_control`` blocks (direct, Bedrock or Vertex Claude)."""
    return provider == "anthropic" or (
        provider in {"bedrock", "bedrock_converse", "vertex_ai", "vertex_ai_beta"} and "claude" in model.lower()
    )


#: ``model=litellm``'s model string when none is given.
DEFAULT_MODEL = "openai/gpt-4.1-mini"


class LiteLLMModel:
    """A real VLM behind litellm. ``name`` is the litellm model string (``openai/gpt-4.1``, ...).

    Options:
        name: the litellm model string: openai/..., anthropic/..., gemini/..., ollama/..., hosted_vllm/... (+ api_base)
        api_base: e.g. http://localhost:8000/v1 for vLLM, http://localhost:11434 for Ollama
        api_mode: chat (Chat Completions, every provider) | responses (OpenAI Responses API)
        reasoning_effort: null | minimal | low | medium | high | xhigh | max (provider permitting)
        max_output_tokens: null: the provider's default
        temperature: null: the provider's default (reasoning models accept no other)
        timeout_s: wall-clock deadline of one attempt, whatever the server sends
        max_attempts: requests per decision; 429/5xx/timeouts/dropped connections are retried
        max_requests_per_minute: the run's provider budget, shared by all its workers (concurrency); the core enforces it
        max_tokens_per_minute: input tokens per minute, likewise
        api_key_env: read the key from this variable instead of the provider's usual one
        api_key: a literal key, for local servers only (never commit a real one)
        drop_params: true: drop parameters a provider does not support instead of failing
        extra_params: more provider parameters, passed to litellm as they are
    """

    name = "litellm"
    privileged = False

    def __init__(
        self,
        name: str | None = DEFAULT_MODEL,
        *,
        backend: str | None = None,
        api_base: str | None = None,
        api_mode: str = "chat",
        reasoning_effort: str | None = None,
        max_output_tokens: int | None = None,
        temperature: float | None = None,
        timeout_s: float = 600.0,
        max_attempts: int = 3,
        api_key_env: str | None = None,
        api_key: str | None = None,
        drop_params: bool = False,
        extra_params: Mapping[str, Any] | None = None,
        max_requests_per_minute: int | None = None,
        max_tokens_per_minute: int | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        # The plugin name when a config names it beside the model string; the run's rate limits,
        # which the core reads from these options and enforces for all workers (ratelimit).
        del backend, max_requests_per_minute, max_tokens_per_minute
        model_name = name if name not in (None, "", "litellm") else None
        if not model_name:
            raise ProviderConfigError(
                "model=litellm needs a litellm model string; set model.name (e.g. "
                "model.name=openai/gpt-4.1-mini or model.name=anthropic/claude-sonnet-4-5)."
            )
        if api_mode not in API_MODES:
            raise ProviderConfigError(f"model.api_mode={api_mode!r} is not valid; use chat or responses.")
        if reasoning_effort is not None and reasoning_effort not in REASONING_EFFORTS:
            raise ProviderConfigError(
                f"model.reasoning_effort={reasoning_effort!r} is not valid; use null or one of "
                f"{', '.join(REASONING_EFFORTS)}."
            )
        if max_output_tokens is not None and (not isinstance(max_output_tokens, int) or max_output_tokens < 1):
            raise ProviderConfigError(
                f"model.max_output_tokens={max_output_tokens!r} is not valid; use null or an integer >= 1."
            )
        if not timeout_s or float(timeout_s) <= 0:
            raise ProviderConfigError(f"model.timeout_s={timeout_s!r} is not valid; use seconds > 0.")
        self.model_name = str(model_name)
        self.api_base = api_base or None
        self.api_mode = api_mode
        self.reasoning_effort = reasoning_effort
        self.max_output_tokens = max_output_tokens
        self.temperature = temperature
        self.timeout_s = float(timeout_s)
        self.policy = RetryPolicy(max_attempts=int(max_attempts))
        self.drop_params = bool(drop_params)
        self.extra_params = dict(extra_params or {})
        self.sleep = sleep
        self._info: EpisodeInfo | None = None
        self._calls = 0

        litellm = load_litellm()
        try:
            _, provider, _, _ = litellm.get_llm_provider(self.model_name, api_base=self.api_base)
        except Exception as exc:  # noqa: BLE001 - litellm raises several types for an unknown provider
            raise ProviderConfigError(
                f"litellm does not know which provider serves model.name={self.model_name!r} ({snippet(exc)}); "
                "prefix it with the provider, e.g. openai/..., anthropic/..., gemini/..., ollama/..., "
                "hosted_vllm/... (with model.api_base)."
            ) from None
        self.provider = str(provider)
        self.api_key = self._resolve_key(api_key, api_key_env)
        self.cache_control = _anthropic_family(self.provider, self.model_name)
        supported = self._supported_params()
        if supported is not None and "tools" not in supported:
            hint = f"; use ollama_chat/{self.model_name.split('/', 1)[-1]}" if self.provider == "ollama" else ""
            raise ProviderConfigError(
                f"litellm cannot send tools to model.name={self.model_name} (provider {self.provider}), "
                f"and the policy answers through the act tool{hint}."
            )
        # Send only what the provider takes: an unknown parameter is a hard 400 on most APIs.
        self.cache_key = ("prompt_cache_key" in supported) if supported is not None else (
            self.provider in CACHE_KEY_PROVIDERS)
        self.parallel_flag = supported is None or "parallel_tool_calls" in supported
        self.output_limit = max_output_tokens or self._model_output_limit()
        self._check_thinking_options()

    # ---- configuration ---------------------------------------------------------------------------

    def _resolve_key(self, api_key: str | None, api_key_env: str | None) -> str | None:
        """The key to send (``None``: let litellm read the provider's usual variable); fails early."""
        if api_key:
            from roboicl_core.secrets import register_secrets

            register_secrets([str(api_key)])  # redacted from files and error messages like env keys
            return str(api_key)
        if api_key_env:
            value = os.environ.get(api_key_env)
            if not value:
                raise ProviderConfigError(
                    f"model.api_key_env={api_key_env} but ${api_key_env} is not set; export it "
                    f"(export {api_key_env}=...) or point model.api_key_env at the variable holding the key."
                )
            return value
        missing = missing_keys(self.model_name, self.provider, self.api_base)
        if not missing:
            return None
        raise ProviderConfigError(
            f"model.name={self.model_name} needs {' or '.join(missing)} in the environment and it is not "
            f"set; export {missing[-1]}=... (or set model.api_key_env=<variable> / model.api_key for a "
            "local server)."
        )

    def _check_thinking_options(self) -> None:
        """Options Anthropic refuses with extended thinking on, refused here before any call is made.

        Extended thinking takes no temperature but 1, and ``max_tokens`` must exceed the thinking
        budget litellm asks for at this ``reasoning_effort``
        (https://docs.claude.com/en/docs/build-with-claude/extended-thinking).
        """
        if not (self.cache_control and self.reasoning_effort):
            return
        if self.temperature is not None and float(self.temperature) != 1.0:
            raise ProviderConfigError(
                f"model.temperature={self.temperature} cannot be used with model.reasoning_effort="
                f"{self.reasoning_effort} on {self.model_name}: Anthropic takes only temperature 1 with extended "
                "thinking; set model.temperature=null (or model.reasoning_effort=null)."
            )
        if self.max_output_tokens is None:
            return
        try:
            thinking = load_litellm().AnthropicConfig.map_reasoning_effort(
                self.reasoning_effort, self.model_name.split("/", 1)[-1], self.provider)
        except Exception:  # noqa: BLE001 - litellm cannot map it: the provider decides
            return
        budget = thinking.get("budget_tokens") if isinstance(thinking, Mapping) else None
        if isinstance(budget, int) and self.max_output_tokens <= budget:
            raise ProviderConfigError(
                f"model.max_output_tokens={self.max_output_tokens} is not above the {budget}-token thinking budget "
                f"of model.reasoning_effort={self.reasoning_effort} on {self.model_name}, and Anthropic refuses "
                f"max_tokens <= thinking.budget_tokens; set model.max_output_tokens above {budget} (or lower "
                "model.reasoning_effort)."
            )

    def _supported_params(self) -> set[str] | None:
        """Chat Completions parameters litellm maps for this provider (``None``: unknown)."""
        try:
            params = load_litellm().get_supported_openai_params(self.model_name,
                                                                custom_llm_provider=self.provider)
        except Exception:  # noqa: BLE001 - an unmapped model: send everything, the provider decides
            return None
        return set(params) if params else None

    def _model_output_limit(self) -> int | None:
        """The most output tokens litellm knows the model to write in one reply (``None``: unknown)."""
        try:
            limit = load_litellm().get_model_info(self.model_name, custom_llm_provider=self.provider)
        except Exception:  # noqa: BLE001 - a model litellm does not map
            return None
        value = limit.get("max_output_tokens") if isinstance(limit, Mapping) else None
        return value if isinstance(value, int) and value > 0 else None

    def _price(self, input_tokens: int, output_tokens: int) -> float | None:
        """litellm's price for this many uncached input and output tokens (``None``: no price)."""
        try:
            prompt, completion = load_litellm().cost_per_token(
                model=self.model_name, custom_llm_provider=self.provider, prompt_tokens=input_tokens,
                completion_tokens=output_tokens)
        except Exception:  # noqa: BLE001 - litellm raises several types for an unpriced model
            return None
        return float(prompt) + float(completion)

    @property
    def label(self) -> str:
        """The model as results and trackers name it: ``litellm:<model string>``."""
        return f"litellm:{self.model_name}"

    # ---- the contract ----------------------------------------------------------------------------

    def start_episode(self, info: EpisodeInfo) -> None:
        self._info = info
        self._calls = 0

    def payload(self, request: Any) -> dict[str, Any]:
        """The keyword arguments for litellm (wire payload from ``roboicl_core.provider_kit``).

        With reasoning on, TRAIN ends as a finished assistant turn (``close_train``) and an
        Anthropic-family model gets the tool offered, not forced, on both paths: Anthropic refuses
        a forced tool with extended thinking (a reply without the act call then comes back to the
        model as a zero-step notice).
        """
        thinking = self.reasoning_effort is not None
        shape: dict[str, Any] = {"close_train": thinking, "force_tool": not (self.cache_control and thinking)}
        extra: dict[str, Any] = {}
        if self.temperature is not None:
            extra["temperature"] = float(self.temperature)
        if self.api_mode == "responses":
            if self.max_output_tokens is not None:
                extra["max_output_tokens"] = self.max_output_tokens
            if self.reasoning_effort is not None:
                # No reasoning summary: OpenAI refuses summaries to unverified organisations.
                extra["reasoning"] = {"effort": self.reasoning_effort}
                if self.provider in CACHE_KEY_PROVIDERS:
                    # store=false: reasoning can only be replayed if it comes back encrypted.
                    extra["include"] = ["reasoning.encrypted_content"]
            body = to_responses(request, self.model_name, cache_key=self.cache_key,
                                          cache_control=self.cache_control,
                                          cache_breakpoints=_openai_breakpoints(self.provider, self.model_name),
                                          **shape, **extra)
        else:
            if self.max_output_tokens is not None:
                extra["max_tokens"] = self.max_output_tokens
            if self.reasoning_effort is not None:
                extra["reasoning_effort"] = self.reasoning_effort
            if self.cache_key:
                extra["prompt_cache_key"] = prompt_cache_key(request)
            body = to_chat_completions(request, self.model_name, cache_control=self.cache_control,
                                                 **shape, **extra)
            if not self.parallel_flag:
                body.pop("parallel_tool_calls", None)
        body.update(self.extra_params)
        return body

    def _transport(self) -> dict[str, Any]:
        out: dict[str, Any] = {"timeout": self.timeout_s, "max_retries": 0}
        if self.api_base:
            out["api_base"] = self.api_base
        if self.api_key:
            out["api_key"] = self.api_key
        if self.drop_params:
            out["drop_params"] = True
        return out

    def _send(self, body: Mapping[str, Any]) -> tuple[Any, list[Invalid]]:
        """One attempt: litellm's response and the invalid usage figures screened out of its reply."""
        litellm = load_litellm()
        screened: list[Invalid] = []
        token = _SCREENED.set(screened)
        try:
            # Retries are ours (bounded, Retry-After aware); the SDK's own are off (max_retries=0).
            if self.api_mode == "responses":
                return litellm.responses(**body, **self._transport()), screened
            return litellm.completion(**body, **self._transport()), screened
        finally:
            _SCREENED.reset(token)

    def propose(self, request: Any) -> ModelReply:
        body = self.payload(request)
        t0 = time.perf_counter()
        try:
            (response, screened), attempts = call_with_retries(
                lambda: self._send(body), self.policy, self.sleep, describe=f"model {self.model_name}",
                deadline_s=self.timeout_s)
        except ProviderError as exc:
            exc.usage = failed_usage(exc.attempts, time.perf_counter() - t0)
            if exc.kind == "undecodable_reply":
                self._calls += 1
                return ModelReply(call=None, usage=exc.usage, error=UNDECODABLE_ARGUMENTS,
                                  raw={"api": self.api_mode, "model": self.model_name, "error": str(exc)})
            raise
        latency = time.perf_counter() - t0
        self._calls += 1
        dump = response_json(response)
        hidden = getattr(response, "_hidden_params", None) or {}
        cost = hidden.get("response_cost") if isinstance(hidden, Mapping) else None
        if cost is None and isinstance(dump, Mapping):
            cost = (dump.get("usage") or {}).get("cost") if isinstance(dump.get("usage"), Mapping) else None
        fallback = Fallback(input_tokens=int(getattr(request, "estimated_tokens", 0) or 0),
                            output_tokens=self.output_limit or len(json.dumps(dump, default=str)),
                            price=self._price, price_source="litellm")
        usage = normalise_usage(dump.get("usage") if isinstance(dump, Mapping) else None, latency_s=latency,
                                cost_usd=cost, failed_attempts=attempts.failed, invalid=screened,
                                fallback=fallback)
        if self.api_mode == "responses":
            call, error = parse_responses_reply(dump)
        else:
            call, error = parse_chat_reply(dump)
        raw = {
            "api": self.api_mode,
            "model": self.model_name,
            "response": dump,
            "failed_attempts": [
                {"kind": f.kind, "status": f.status, "message": f.message, "retry_after_s": f.retry_after_s}
                for f in attempts.faults
            ],
            "waited_s": round(attempts.waited_s, 3),
        }
        return ModelReply(call=call, usage=usage, error=error, raw=raw)


__all__ = ["LiteLLMModel", "NO_KEY_PROVIDERS", "load_litellm", "missing_keys"]
