"""``gate=jev_llm``: any litellm text model answers one typed question per segment boundary.

The question is the same facts the rule-based gate reads (``facts.question_facts``: proprioception,
tracking residuals, controller events, the plan note and the next segment's rows; never an image),
and the answer is forced into a JSON schema ``{approve, probability, reason}``. The gate approves
only when the model approves *and* its probability reaches ``threshold``.

Transport retries, fault classification, reply reading and usage normalisation are the core's
provider kit (``roboicl_core.provider_kit``); litellm itself comes from the litellm plugin
(``load_litellm``, ``missing_keys``). A gate that cannot answer (provider down after retries,
an answer that breaks the schema) rejects: a replan is always a safe fallback, and the reason is
recorded in the vote. Configuration mistakes (no model, missing key, bad option) fail at
construction, before any episode.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

from roboicl_core.contracts import GateContext
from roboicl_core.provider_kit import (
    ProviderConfigError,
    ProviderError,
    RetryPolicy,
    answer_text,
    call_with_retries,
    failed_usage,
    normalise_usage,
    strict_schema,
)
from roboicl_core.types import GateJudgment, Usage
from roboicl_litellm.backend import load_litellm, missing_keys

from .facts import question_facts
from .rules import GateConfigError, JevGate, check_threshold

#: The answer's schema (OpenAI strict structured outputs: every property required, no extras).
JUDGMENT_SCHEMA: dict[str, Any] = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "approve": {"type": "boolean"},
        "probability": {"type": "number", "minimum": 0, "maximum": 1},
        "reason": {"type": "string", "maxLength": 300},
    },
    "required": ["approve", "probability", "reason"],
}

SYSTEM_PROMPT = (
    "You are a fast gate inside a robot controller. A slow policy model planned several rows of "
    "end-effector increments; the robot has executed part of the plan. Decide whether the robot may "
    "execute the next segment of the SAME plan without asking the policy for a new one. You see "
    "proprioception, execution tracking residuals (commanded vs observed end-effector pose), controller "
    "events, the policy's execution note and the next rows; you see no camera images. Approve only "
    "when the execution so far matches the plan and nothing suggests the plan is stale: no controller "
    "events, small residuals, gripper commands consistent with the plan's intent, and enough rows left. "
    "Grasps, releases and contact are where a fresh look pays. probability is your probability that "
    "executing the next segment unchanged is at least as good as replanning now. Answer with the JSON "
    "object only."
)

QUESTION = "May the robot execute the next segment of its current plan without a new policy call?"


def judgment_from_text(text: str) -> tuple[bool, float, str] | str:
    """``(approve, probability, reason)`` from the model's JSON answer, or what is wrong with it."""
    try:
        value = json.loads(text)
    except (json.JSONDecodeError, TypeError, ValueError):
        return f"gate answer is not JSON: {str(text)[:80]!r}"
    if not isinstance(value, dict):
        return "gate answer is not a JSON object"
    approve, p, reason = value.get("approve"), value.get("probability"), value.get("reason", "")
    if not isinstance(approve, bool):
        return "gate answer has no boolean approve"
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= float(p) <= 1.0:
        return "gate answer has no probability in [0, 1]"
    return approve, float(p), str(reason)


class JevLLMGate:
    """A litellm text model as the reuse judge (``gate.model=<litellm model string>``).

    Options:
        model: litellm model string (openai/..., anthropic/..., ollama_chat/...)
        threshold: approve only when the model approves with at least this probability
        api_base: e.g. http://localhost:11434 for Ollama
        api_key_env: read the key from this variable instead of the provider's usual one
        api_key: a literal key, for local servers only
        response_format: json_schema | json_object (providers without structured outputs)
        temperature: null: the provider's default
        max_output_tokens: most tokens of the judgment
        timeout_s: per attempt; a gate that cannot answer rejects (a normal replan)
        max_attempts: requests per judgment
        prefilter: true: skip the call when a rule-based hard condition already fails
        drop_params: true: drop parameters a provider does not support instead of failing
        extra_params: more provider parameters, passed to litellm as they are
    """

    name = "jev_llm"

    def __init__(
        self,
        model: str | None = None,
        *,
        threshold: float = 0.7,
        api_base: str | None = None,
        api_key_env: str | None = None,
        api_key: str | None = None,
        response_format: str = "json_schema",
        temperature: float | None = None,
        max_output_tokens: int | None = 200,
        timeout_s: float = 30.0,
        max_attempts: int = 2,
        prefilter: bool = False,
        drop_params: bool = False,
        extra_params: Mapping[str, Any] | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not model:
            raise GateConfigError(
                "gate=jev_llm needs a litellm text model; set gate.model (e.g. gate.model=openai/gpt-4.1-nano "
                "or gate.model=ollama_chat/qwen2.5 with gate.api_base)."
            )
        if response_format not in ("json_schema", "json_object"):
            raise GateConfigError(
                f"gate.response_format={response_format!r} is not valid; use json_schema (structured "
                "outputs) or json_object (providers without JSON-schema support)."
            )
        if not timeout_s or float(timeout_s) <= 0:
            raise GateConfigError(f"gate.timeout_s={timeout_s!r} is not valid; use seconds > 0.")
        if max_output_tokens is not None and (isinstance(max_output_tokens, bool)
                                              or not isinstance(max_output_tokens, int) or max_output_tokens < 1):
            raise GateConfigError(f"gate.max_output_tokens={max_output_tokens!r} is not valid; use null or >= 1.")
        self.model = str(model)
        self.threshold = check_threshold(threshold)
        self.api_base = api_base or None
        self.response_format = response_format
        self.temperature = temperature
        self.max_output_tokens = max_output_tokens
        self.timeout_s = float(timeout_s)
        try:
            self.policy = RetryPolicy(max_attempts=int(max_attempts))
        except ProviderConfigError as exc:
            raise GateConfigError(str(exc).replace("model.", "gate.")) from None
        # The rule judge's hard conditions can spare a call whose answer is already known.
        self.prefilter = JevGate(threshold=self.threshold) if prefilter else None
        self.drop_params = bool(drop_params)
        self.extra_params = dict(extra_params or {})
        self.sleep = sleep

        litellm = load_litellm()
        try:
            _, provider, _, _ = litellm.get_llm_provider(self.model, api_base=self.api_base)
        except Exception as exc:  # noqa: BLE001 - litellm raises several types for an unknown provider
            raise GateConfigError(
                f"litellm does not know which provider serves gate.model={self.model!r} ({str(exc)[:120]}); "
                "prefix it with the provider, e.g. openai/..., anthropic/..., ollama_chat/..."
            ) from None
        self.provider = str(provider)
        self.api_key = self._resolve_key(api_key, api_key_env)

    def _resolve_key(self, api_key: str | None, api_key_env: str | None) -> str | None:
        if api_key:
            return str(api_key)
        if api_key_env:
            value = os.environ.get(api_key_env)
            if not value:
                raise GateConfigError(
                    f"gate.api_key_env={api_key_env} but ${api_key_env} is not set; export it or point "
                    "gate.api_key_env at the variable holding the key."
                )
            return value
        missing = missing_keys(self.model, self.provider, self.api_base)
        if not missing:
            return None
        raise GateConfigError(
            f"gate.model={self.model} needs {' or '.join(missing)} in the environment and it is not set; "
            f"export {missing[-1]}=... (or set gate.api_key_env / gate.api_key for a local server)."
        )

    # ---- the question -------------------------------------------------------------------------

    def messages(self, context: GateContext) -> list[dict[str, str]]:
        """System prompt and one user message: the question and the facts as JSON text."""
        facts = {"question": QUESTION, **question_facts(context)}
        return [
            {"role": "system", "content": SYSTEM_PROMPT},
            {"role": "user", "content": json.dumps(facts, separators=(",", ":"))},
        ]

    def payload(self, context: GateContext) -> dict[str, Any]:
        if self.response_format == "json_schema":
            fmt: dict[str, Any] = {
                "type": "json_schema",
                # Within OpenAI's strict subset (no maxLength: the limit moves into the description).
                "json_schema": {"name": "gate_judgment", "strict": True, "schema": strict_schema(JUDGMENT_SCHEMA)},
            }
        else:
            fmt = {"type": "json_object"}
        body: dict[str, Any] = {"model": self.model, "messages": self.messages(context), "response_format": fmt}
        if self.temperature is not None:
            body["temperature"] = float(self.temperature)
        if self.max_output_tokens is not None:
            body["max_tokens"] = self.max_output_tokens
        body.update(self.extra_params)
        return body

    def _send(self, body: Mapping[str, Any]) -> Any:
        transport: dict[str, Any] = {"timeout": self.timeout_s, "max_retries": 0}
        if self.api_base:
            transport["api_base"] = self.api_base
        if self.api_key:
            transport["api_key"] = self.api_key
        if self.drop_params:
            transport["drop_params"] = True
        return load_litellm().completion(**body, **transport)

    # ---- the contract ---------------------------------------------------------------------------

    def judge(self, context: GateContext) -> GateJudgment:
        if self.prefilter is not None:
            reason = self.prefilter.veto(context)
            if reason is not None:
                return GateJudgment(approve=False, probability=0.0, reason=f"prefilter: {reason}")
        body = self.payload(context)
        t0 = time.perf_counter()
        try:
            response, attempts = call_with_retries(lambda: self._send(body), self.policy, self.sleep,
                                                   describe=f"gate model {self.model}", deadline_s=self.timeout_s)
        except ProviderError as exc:
            usage = failed_usage(exc.attempts, time.perf_counter() - t0)
            return GateJudgment(approve=False, probability=0.0, reason=f"gate unavailable: {exc.kind}",
                                usage=usage)
        latency = time.perf_counter() - t0
        dump = response.model_dump() if hasattr(response, "model_dump") else dict(response)
        usage: Usage = normalise_usage(dump.get("usage"), latency_s=latency, failed_attempts=attempts.failed)
        text = answer_text(dump)
        answer = judgment_from_text(text) if text is not None else "gate answer held no text"
        if isinstance(answer, str):
            return GateJudgment(approve=False, probability=0.0, reason=answer, usage=usage)
        approve, p, reason = answer
        ok = approve and p >= self.threshold
        if approve and not ok:
            reason = f"p={p:.2f} below threshold {self.threshold:g}: {reason}"
        return GateJudgment(approve=ok, probability=p, reason=reason, usage=usage)


__all__ = ["JUDGMENT_SCHEMA", "JevLLMGate", "QUESTION", "SYSTEM_PROMPT", "judgment_from_text"]
