"""Provider fault injection: a fixed share of calls to a real local HTTP provider fail, episodes finish.

``model=litellm`` talks to ``fake_provider.FakeProvider`` on 127.0.0.1 through litellm, unchanged.
A fixed cycle of server behaviours makes 7 of every 18 requests fail at the transport (429 with
Retry-After, 500, a stall past the client timeout, connection resets, a body cut off mid-JSON) and
one more a well-formed reply without a tool call. The suite runs on the toy arm (a third-party
plugin, ``tests/support/toy_plugin.py``) and must finish every episode, never spend more than ``max_attempts``
requests on one decision, wait what the provider asked, and count every failed attempt in the
accounting (per reply, per episode, in ``results.jsonl``) without ever showing it to the model.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.artifacts import read_jsonl
from roboicl_core.evaluate import run_suite
from roboicl_core.settings import resolve
from tests.support import fake_provider as fp
from tests.support import toy_plugin

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")

KEY = "sk-faults-not-a-real-key-0001"
H = 5
STEP_LIMIT = 30
TIMEOUT_S = 0.3
MAX_ATTEMPTS = 3


def hold_still() -> dict:
    rows = np.zeros((H, 7))
    rows[:, 6] = 1.0
    return {"actions": rows.tolist(), "execution_note": "hold still"}


OK = fp.tool_call(hold_still())
#: What the provider does to each request, in order, then again: (action, transport fault kind or None).
CYCLE = [
    (fp.status(429, "rate_limit_exceeded", headers={"Retry-After": "2"}), "rate_limit"),
    (OK, None),
    (fp.status(500), "server"),
    (OK, None),
    (OK, None),
    (fp.stall(2 * TIMEOUT_S, then=OK), "timeout"),
    (OK, None),
    (fp.reset(), "connection"),
    (OK, None),
    (fp.truncated(), "bad_response"),
    (OK, None),
    (fp.text_only("The cube is to the left, I will move there."), None),  # a reply, but no act call
    (OK, None),
    (fp.status(503, "overloaded_error"), "server"),  # two failures in a row: still within 3 attempts
    (fp.reset(), "connection"),
    (OK, None),
    (OK, None),
    (OK, None),
]
FAILING_SHARE = sum(kind is not None for _, kind in CYCLE) / len(CYCLE)


class Schedule:
    """A FakeProvider default action that walks ``CYCLE`` (thread-safe: one request at a time)."""

    def __init__(self) -> None:
        self.served: list[str | None] = []
        self._lock = threading.Lock()

    def action(self) -> fp.Action:
        def respond(handler, req):
            with self._lock:
                action, kind = CYCLE[len(self.served) % len(CYCLE)]
                self.served.append(kind)
            action.respond(handler, req)

        return fp.Action(respond, "schedule")


class Sleeps(list):
    def __call__(self, seconds: float) -> None:
        self.append(seconds)  # the waits are asserted, not spent


@pytest.fixture(scope="module")
def litellm():
    from roboicl_litellm.backend import load_litellm

    return load_litellm()


@pytest.fixture
def suite(third_party, tmp_path, litellm):
    """(settings, model, schedule, server) for a toy-arm suite against the faulty local provider."""
    from roboicl_litellm.backend import LiteLLMModel

    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    schedule = Schedule()
    with fp.FakeProvider(lifetime_s=120, default=schedule.action()) as server:

        def make(layouts=(0, 1)):
            with initialize_config_module("roboicl_conf", version_base="1.3"):
                cfg = compose("config", overrides=[
                    "embodiment=toy_arm", "model=litellm", "model.name=openai/fake-vlm",
                    f"layouts=[{','.join(map(str, layouts))}]", f"step_limit={STEP_LIMIT}", "video=false",
                    f"run_dir={tmp_path / 'run'}", f"demo_store={tmp_path / 'demos'}",
                ])
            settings = resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())
            model = LiteLLMModel("openai/fake-vlm", api_base=server.url + "/v1", api_key=KEY,
                                 timeout_s=TIMEOUT_S, max_attempts=MAX_ATTEMPTS, sleep=Sleeps())
            return settings, model

        yield make, schedule, server


def replies(run_dir: Path, key: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((run_dir / "episodes" / key / "replies").glob("*.json"))]


def test_episodes_finish_with_a_fixed_share_of_failing_calls(suite):
    make, schedule, server = suite
    settings, model = make()
    rows = run_suite(settings, progress=False, model=model)
    run_dir = Path(settings.run_dir)

    assert len(rows) == 2 and all(r["steps"] == STEP_LIMIT for r in rows)  # every episode completed
    served = schedule.served
    failed = [k for k in served if k is not None]
    assert len(served) == len(server.requests) >= len(CYCLE)  # the whole cycle was exercised
    assert set(failed) == {"rate_limit", "server", "timeout", "connection", "bad_response"}
    assert abs(len(failed) / len(served) - FAILING_SHARE) < 0.15
    print(f"{len(served)} requests, {len(failed)} failed ({len(failed) / len(served):.0%}), "
          f"{sum(r['model_calls'] for r in rows)} model calls, {len(rows)} episodes complete")

    # Accounting: every failed attempt is counted once, per episode and in results.jsonl.
    assert sum(r["failed_attempts"] for r in rows) == len(failed)
    assert sum(r["model_calls"] for r in rows) == len(served) - len(failed)
    assert [r["failed_attempts"] for r in read_jsonl(run_dir / "results.jsonl")] == [
        r["failed_attempts"] for r in rows]

    # Retries stay within bounds; each reply on disk says what it cost; waits follow the policy.
    per_decision = []
    for r in rows:
        recorded = replies(run_dir, r["key"])
        assert len(recorded) == r["model_calls"]
        assert sum(rep["usage"]["failed_attempts"] for rep in recorded) == r["failed_attempts"]
        for rep in recorded:
            faults = rep["raw"]["failed_attempts"]
            assert len(faults) == rep["usage"]["failed_attempts"] <= MAX_ATTEMPTS - 1
            per_decision.append([f["kind"] for f in faults])
    assert ["server", "connection"] in per_decision  # the double fault was one decision, retried twice
    assert model.sleep.count(2.0) >= 1  # Retry-After: 2 was honoured
    assert all(s in (1.0, 2.0) for s in model.sleep) and len(model.sleep) == len(failed)

    # The reply without a tool call became a zero-step notice the model saw; faults never reach it.
    assert sum(r["rejected_calls"] for r in rows) >= 1
    bodies = [json.dumps(req.body) for req in server.requests if isinstance(req.body, dict)]
    assert any("no_valid_act_call" in b and "The cube is to the left" in b for b in bodies)
    assert not any("failed_attempts" in b or "rate_limit" in b or "Retry-After" in b for b in bodies)


def test_faults_beyond_the_retry_bound_stop_the_run_and_a_rerun_resumes(suite):
    from roboicl_core.provider_kit import ProviderError

    make, schedule, server = suite
    settings, model = make(layouts=(0, 1))
    # Episode 0 takes 6 decisions; then the provider fails three times in a row.
    server.script(*[OK] * 6, fp.status(500), fp.status(502), fp.status(500, message="still down"))
    with pytest.raises(ProviderError, match="failed 3 time") as info:
        run_suite(settings, progress=False, model=model)
    assert info.value.attempts == MAX_ATTEMPTS and info.value.usage.failed_attempts == MAX_ATTEMPTS
    run_dir = Path(settings.run_dir)
    done = read_jsonl(run_dir / "results.jsonl")
    assert [r["layout"] for r in done] == [0] and done[0]["failed_attempts"] == 0

    server.reset()
    settings, model = make(layouts=(0, 1))
    rows = run_suite(settings, progress=False, model=model)
    assert sorted(r["layout"] for r in rows) == [0, 1]
    assert [r["layout"] for r in read_jsonl(run_dir / "results.jsonl")] == [0, 1]
    assert all(len(rep["raw"]["failed_attempts"]) < MAX_ATTEMPTS for rep in replies(run_dir, rows[1]["key"]))
