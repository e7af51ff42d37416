"""Action reuse: the loop runs exactly the approved plan rows, controller events force a replan,
gates never see images, and the accounting says how many calls were saved. The Jev gates (rules
and a litellm text model behind a local HTTP server) and the experiment config."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import replace

import numpy as np
import pytest

from roboicl_core import plugins
from roboicl_core.contracts import Gate, GateContext
from roboicl_core.episode import EpisodeSettings, run_episode
from roboicl_core.gates import NoGate
from roboicl_core.instructions import act_tool
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import message_bytes
from roboicl_core.types import (
    ArmState,
    GateJudgment,
    Observation,
    RobotState,
    Usage,
)
from tests.support import fake_provider as fp
from tests.support.list_model import ListModel
from tests.support.toy_arm import REACH_TASK, TOY_ARM_SPEC, ToyArm

P, H = 15, 5


class ScriptGate:
    """Votes from a list (True/False; the last repeats) and keeps every context it was given."""

    name = "script"

    def __init__(self, votes=(True,)):
        self.votes = list(votes)
        self.contexts: list[GateContext] = []

    def judge(self, context: GateContext) -> GateJudgment:
        self.contexts.append(context)
        vote = self.votes[min(len(self.contexts) - 1, len(self.votes) - 1)]
        return GateJudgment(approve=vote, probability=1.0 if vote else 0.0, reason="scripted vote",
                            usage=Usage(input_tokens=3, output_tokens=1, latency_s=0.001, calls=1))


def plan(rows: int = P, dx=0.0) -> str:
    """``rows`` rows moving +x by ``dx`` (a number or one per row), gripper open."""
    a = np.zeros((rows, 7))
    a[:, 0] = dx
    a[:, 6] = 1.0
    return json.dumps({"actions": np.round(a, 6).tolist(), "execution_note": "move along +x"})


class RecordingArm(ToyArm):
    """The toy arm, counting renders and keeping every IK target it was asked for."""

    def __init__(self, spec=TOY_ARM_SPEC):
        super().__init__(spec)
        self.renders = 0
        self.targets: list[np.ndarray] = []
        self.observed: list[np.ndarray] = []

    def observe(self, render: bool = True) -> Observation:
        self.renders += bool(render)
        return super().observe(render)

    def solve_ik(self, targets, seed_q):
        self.targets.append(np.asarray(targets["arm"], float).copy())
        self.observed.append(np.asarray(super().observe(render=False).state.arms["arm"].ee_pose, float))
        return super().solve_ik(targets, seed_q)


@pytest.fixture
def arm():
    a = RecordingArm()
    yield a
    a.close()


def run(arm, model, gate, step_limit=3 * P, plan_rows=P, **kw):
    return run_episode(arm, REACH_TASK, 0, 0, model, SELECTORS["anchored"](),
                       EpisodeSettings(horizon=H, slots=5, step_limit=step_limit, plan_rows=plan_rows, **kw),
                       gate=gate)


def last_receipt(request) -> dict:
    outputs = [m["output"] for m in request.to_json()["messages"] if m.get("type") == "tool_result"]
    return json.loads(outputs[-1])


# ---- the loop --------------------------------------------------------------------------------------


def test_reuse_executes_exactly_the_approved_rows(arm):
    dx = [0.001 * (i + 1) for i in range(P)]  # every row distinct, so rows can be told apart
    model = ListModel([plan(dx=dx)])
    gate = ScriptGate([True, False])
    result = run(arm, model, gate, step_limit=2 * H)
    # One call; segment 1 (rows 0-4), one approved segment (rows 5-9), then the episode ended.
    assert result.model_calls == 1 and result.steps == 2 * H
    assert result.reused_steps == H and result.gate_calls == 1 and result.gate_approvals == 1
    # Each commanded target is the observed EE pose at the segment start plus that row's increments:
    # the plan's rows 0..9 in order, re-anchored where the reused segment starts.
    assert len(arm.targets) == 2 * H
    for seg in (0, 1):
        base = arm.observed[seg * H][:3]
        for k in range(H):
            row = seg * H + k
            expected = base[0] + sum(dx[seg * H: row + 1])
            assert arm.targets[row][0] == pytest.approx(expected, abs=1e-6)
    ctx = gate.contexts[0]
    assert len(ctx.executed_rows) == H and len(ctx.remaining_rows) == P - H
    assert ctx.remaining_rows[0, 0] == pytest.approx(dx[H]) and ctx.segment_length == H


def test_a_reused_segment_is_part_of_the_same_interaction(arm):
    model = ListModel([plan(dx=0.002)])
    gate = ScriptGate([True, False])
    result = run(arm, model, gate, step_limit=3 * H)
    assert result.model_calls == 2 and result.executed_chunks == 2
    second = model.requests[1]
    assert second.step == 2 * H and second.meta["interactions"] == 1
    receipt = last_receipt(second)
    assert receipt["executed_step_interval"] == [0, 2 * H]
    assert (receipt["predicted_steps"], receipt["dispatched_steps"], receipt["executed_steps"]) == (P, 2 * H, 2 * H)
    assert receipt["unexecuted_steps"] == P - 2 * H
    assert receipt["executed_prediction_indices_inclusive"] == [0, 2 * H - 1]
    assert receipt["reused_steps"] == H
    assert [v["approve"] for v in receipt["gate_votes"]] == [True, False]
    assert receipt["gate_votes"][0]["step"] == H and receipt["gate_votes"][1]["step"] == 2 * H
    # Only decision points render: reset, then the end of each interaction.
    assert arm.renders == 1 + result.executed_chunks


def test_a_rejected_vote_leaves_the_receipt_as_without_a_gate(arm):
    model = ListModel([plan(dx=0.002)])
    run(arm, model, ScriptGate([False]), step_limit=2 * H)
    receipt = last_receipt(model.requests[1])
    assert "reused_steps" not in receipt and "gate_votes" not in receipt
    assert receipt["executed_steps"] == H and receipt["unexecuted_steps"] == P - H


def _walled_arm(x_limit_offset: float) -> RecordingArm:
    probe = ToyArm()
    x0 = float(probe.reset(REACH_TASK, 0, 0).state.arms["arm"].ee_pose[0])
    probe.close()
    spec = replace(TOY_ARM_SPEC, workspace_low=(-5.0, -5.0, -5.0), workspace_high=(x0 + x_limit_offset, 5.0, 5.0))
    return RecordingArm(spec)


def test_a_controller_event_always_forces_a_replan():
    arm = _walled_arm(0.035)  # rows of +1 cm: row 3 leaves the workspace
    try:
        model = ListModel([plan(dx=0.01), plan(dx=0.0)])
        gate = ScriptGate([True])  # would approve anything
        result = run(arm, model, gate, step_limit=2 * H)
        first_plan = [c for c in gate.contexts if c.plan_start_step == 0]
        assert first_plan == [], "the gate must not be asked after a segment with a controller event"
        receipt = last_receipt(model.requests[1])
        assert receipt["controller_events"][0]["type"] == "action_rejected_workspace"
        assert model.requests[1].step == receipt["executed_steps"] < H
        assert result.model_calls == 2 and result.steps == 2 * H
    finally:
        arm.close()


def test_an_event_inside_a_reused_segment_ends_reuse_with_plan_row_indices():
    arm = _walled_arm(0.03)
    try:
        dx = [0.001] * H + [0.01] * (P - H)  # segment 1 stays inside; segment 2 hits the wall
        model = ListModel([plan(dx=dx), plan(dx=0.0)])
        gate = ScriptGate([True])
        run(arm, model, gate, step_limit=3 * H)
        # asked once about the first plan (after its clean segment), never after the event
        assert [c.step for c in gate.contexts if c.plan_start_step == 0] == [H]
        receipt = last_receipt(model.requests[1])
        event = receipt["controller_events"][0]
        assert event["type"] == "action_rejected_workspace"
        assert H < event["action_index"] < 2 * H  # an index into the act call's rows
        assert receipt["executed_steps"] == event["action_index"]
        assert receipt["reused_steps"] == event["action_index"] - H
        assert model.requests[1].step == event["action_index"]
    finally:
        arm.close()


def test_gates_never_receive_images(arm):
    gate = ScriptGate([True])
    run(arm, ListModel([plan(dx=0.001)]), gate, step_limit=2 * P)
    assert gate.contexts
    assert not any(f.name in ("images", "observation") for f in dataclasses.fields(GateContext))

    def walk(value, path="context"):
        assert not isinstance(value, (Observation, bytes, bytearray)), path
        if isinstance(value, np.ndarray):
            assert value.ndim <= 2, f"{path} holds a {value.ndim}-d array"
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            for f in dataclasses.fields(value):
                walk(getattr(value, f.name), f"{path}.{f.name}")
        elif isinstance(value, dict) or hasattr(value, "items"):
            for k, v in value.items():
                walk(v, f"{path}[{k!r}]")
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                walk(v, f"{path}[{i}]")

    for ctx in gate.contexts:
        assert isinstance(ctx.state, RobotState)
        walk(ctx)


def test_calls_saved_accounting(arm):
    pure = run(arm, ListModel([plan()]), NoGate(), step_limit=2 * P)
    assert (pure.model_calls, pure.reused_steps, pure.gate_calls) == (2 * P // H, 0, 0)
    assert pure.plan_rows == P and pure.horizon == H

    gated = run(arm, ListModel([plan()]), ScriptGate([True]), step_limit=2 * P)
    # Every plan runs all three segments: 2 calls instead of 6, two votes per plan.
    assert gated.model_calls == 2 and gated.executed_chunks == 2
    assert gated.reused_steps == 2 * P - 2 * H
    assert gated.gate_calls == gated.gate_approvals == 4
    assert gated.gate_usage.input_tokens == 12 and gated.gate_seconds >= 0.0
    assert gated.steps == pure.steps == 2 * P

    capped = run(arm, ListModel([plan()]), ScriptGate([True]), step_limit=2 * P, max_reused_segments=1)
    assert capped.model_calls == 3 and capped.gate_calls == 3 and capped.reused_steps == 3 * H

    from roboicl_core.evaluate import result_row
    from roboicl_core.settings import RunSettings

    settings = RunSettings(
        command="run", embodiment="toy", embodiment_options={}, tasks=(REACH_TASK,), model="list",
        model_options={}, memory="anchored", memory_options={}, gate="script", gate_options={}, shots=0,
        blocks_per_demo=12, layouts=(0,), seed=0, episodes=1, demo_store="", run_dir="", video=False,
        episode=EpisodeSettings(horizon=H, slots=5, image_cap=50, max_corrections=2, step_limit=2 * P, plan_rows=P),
    )
    row = result_row(gated, settings, "k", "fp", False, model=ListModel.name)
    assert (row["model_calls"], row["reused_steps"], row["gate_calls"], row["gate_approvals"]) == (2, 20, 4, 4)
    assert row["plan_rows"] == P and row["gate_tokens_in"] == 12


def test_without_plan_rows_a_gate_changes_nothing(arm):
    def requests(gate):
        model = ListModel([plan(rows=H, dx=0.002)])
        run(arm, model, gate, step_limit=3 * H, plan_rows=None)
        return [[message_bytes(m) for m in r.messages] + [json.dumps(r.tool).encode(), r.instructions.encode()]
                for r in model.requests]

    plain = requests(None)
    gate = ScriptGate([True])
    assert requests(gate) == plain == requests(NoGate())
    assert gate.contexts == []  # P = H: nothing left to reuse, never consulted


def test_plan_rows_below_the_horizon_is_refused(arm):
    with pytest.raises(ValueError, match="plan_rows=3 is below"):
        run(arm, ListModel([plan(rows=3)]), None, plan_rows=3)


def test_the_act_tool_and_instructions_ask_for_the_plan(arm):
    model = ListModel([plan()])
    run(arm, model, ScriptGate([False]), step_limit=H)
    request = model.requests[0]
    acts = request.tool["parameters"]["properties"]["actions"]
    assert (acts["minItems"], acts["maxItems"]) == (P, P) and f"[{P},7]" in request.tool["description"]
    assert f"Predict exactly {P} rows per act call: a plan executed in segments of {H} rows" in request.instructions
    assert model.info.horizon == P  # a backend predicts the plan
    assert act_tool(TOY_ARM_SPEC, H) == act_tool(TOY_ARM_SPEC, H, plan_rows=H)


# ---- gate=jev (rules) ------------------------------------------------------------------------------


def ctx(pos_err=0.002, rot_err=0.01, events=(), remaining=P - H, grip_now=1.0, grip_next=1.0, grip_done=1.0):
    state = RobotState({"left": ArmState(np.zeros(6), grip_now, np.array([0, 0, 0.3, 1, 0, 0, 0.0])),
                        "right": ArmState(np.zeros(6), 1.0, np.array([0, 0, 0.3, 1, 0, 0, 0.0]))})
    rows = np.zeros((remaining, 14))
    rows[:, 6], rows[:, 13] = grip_next, 1.0
    done = np.zeros((H, 14))
    done[:, 6], done[:, 13] = grip_done, 1.0
    track = {a: {"position_error_m": pos_err, "orientation_error_rad": rot_err} for a in ("left", "right")}
    return GateContext(state=state, latest_tracking=track, controller_events=list(events), execution_note="reach",
                       remaining_rows=rows, segment_length=H, executed_rows=done, step=H, step_limit=300,
                       arm_names=("left", "right"), plan_rows=P, segment_index=1, reused_steps=0, plan_start_step=0,
                       max_translation_m=0.03, max_rotation_rad=0.15)


@pytest.fixture(scope="module")
def jev():
    return plugins.registry().get("gate", "jev")()


def test_jev_is_registered_and_follows_the_gate_contract(jev):
    assert isinstance(jev, Gate) and jev.name == "jev"
    assert "jev_llm" in plugins.registry().names("gate")


def test_jev_approves_good_tracking_and_probability_falls_with_residuals(jev):
    good = jev.judge(ctx())
    assert good.approve and good.probability > 0.95
    probs = [jev.judge(ctx(pos_err=e)).probability for e in (0.0, 0.01, 0.02, 0.025, 0.04)]
    assert probs == sorted(probs, reverse=True) and probs[3] < 0.5
    bad = jev.judge(ctx(pos_err=0.03))
    assert not bad.approve and "below threshold" in bad.reason
    assert not jev.judge(ctx(rot_err=0.2)).approve


@pytest.mark.parametrize(
    "kw, reason",
    [
        ({"events": [{"type": "chunk_interrupted_tracking_error"}]}, "controller event"),
        ({"remaining": H - 1}, "plan rows left"),
        ({"grip_next": 0.0}, "opens or closes the left gripper"),
        ({"grip_now": 0.0}, "differs from the plan"),
    ],
)
def test_jev_hard_conditions_veto(jev, kw, reason):
    j = jev.judge(ctx(**kw))
    assert not j.approve and j.probability == 0.0 and reason in j.reason


def test_jev_options():
    make = plugins.registry().get("gate", "jev")
    assert make(gripper_change="allow").judge(ctx(grip_next=0.0)).approve
    assert make(min_remaining_rows=2).judge(ctx(remaining=3)).approve
    assert not make(threshold=0.999).judge(ctx(pos_err=0.01)).approve
    with pytest.raises(ValueError, match="gate=jev takes no option thresh"):
        make(thresh=0.5)
    with pytest.raises(ValueError, match="gate.threshold=2"):
        make(threshold=2)


def test_jev_gates_a_bimanual_spec_in_the_loop(arm):
    """The rule gate in a real episode: small residuals on a slow plan are approved."""
    gate = plugins.registry().get("gate", "jev")()
    result = run(arm, ListModel([plan(dx=0.001)]), gate, step_limit=P)
    assert result.model_calls == 1 and result.reused_steps == P - H and result.gate_approvals == 2


# ---- gate=jev_llm (litellm, local HTTP server) -----------------------------------------------------


@pytest.fixture(scope="module")
def server():
    with fp.FakeProvider(lifetime_s=120) as provider:
        yield provider


@pytest.fixture
def llm_gate(server):
    server.reset()
    make = plugins.registry().get("gate", "jev_llm")

    def build(**kw):
        kw.setdefault("model", "openai/gate-model")
        kw.setdefault("api_base", server.url + "/v1")
        kw.setdefault("api_key", "sk-test-not-a-real-key")
        kw.setdefault("sleep", lambda s: None)
        return make(**kw)

    yield build
    server.reset()


def answer(approve=True, probability=0.9, reason="tracking is clean"):
    return fp.text_only(json.dumps({"approve": approve, "probability": probability, "reason": reason}),
                        usage=fp.Usage(input_tokens=400, cached_tokens=0, output_tokens=20, reasoning_tokens=0))


def test_jev_llm_asks_a_typed_question_without_images(llm_gate, server):
    gate = llm_gate()
    server.script(answer())
    j = gate.judge(ctx())
    assert j.approve and j.probability == 0.9 and j.reason == "tracking is clean"
    assert j.usage.input_tokens == 400 and j.usage.output_tokens == 20 and j.usage.calls == 1
    body = server.requests[-1].body
    assert body["model"] == "gate-model"
    fmt = body["response_format"]
    assert fmt["type"] == "json_schema" and fmt["json_schema"]["strict"] is True
    assert fmt["json_schema"]["schema"]["required"] == ["approve", "probability", "reason"]
    from tests.support import provider_rules

    assert provider_rules.check("openai_chat", body) == []  # OpenAI's strict subset: maxLength was refused
    assert all(isinstance(m["content"], str) for m in body["messages"])  # text only, no image parts
    text = json.dumps(body)
    assert "image_url" not in text and "base64" not in text
    facts = json.loads(body["messages"][-1]["content"])
    assert facts["plan"]["rows_remaining"] == P - H and facts["execution_note"] == "reach"
    assert set(facts["arms"]) == {"left", "right"}


def test_jev_llm_threshold_and_bad_answers_reject(llm_gate, server):
    gate = llm_gate(threshold=0.8)
    server.script(answer(probability=0.6),
                  fp.text_only("I think yes"),
                  fp.text_only(json.dumps({"approve": "yes", "probability": 0.9, "reason": ""})),
                  answer(approve=False, probability=0.95, reason="gripper about to close"))
    low = gate.judge(ctx())
    assert not low.approve and "below threshold 0.8" in low.reason
    assert not gate.judge(ctx()).approve
    typed = gate.judge(ctx())
    assert not typed.approve and "boolean approve" in typed.reason
    no = gate.judge(ctx())
    assert not no.approve and no.reason == "gripper about to close"


def test_jev_llm_unavailable_provider_means_a_replan(llm_gate, server):
    gate = llm_gate(max_attempts=2)
    server.script(fp.status(500), fp.status(503))
    j = gate.judge(ctx())
    assert not j.approve and "gate unavailable" in j.reason and j.usage.failed_attempts == 2


def test_jev_llm_gate_timeout_s_is_a_deadline_against_a_trickling_provider(llm_gate, server):
    import time

    gate = llm_gate(max_attempts=1, timeout_s=2)
    server.script(fp.trickle(0.2, 30.0))
    t0 = time.perf_counter()
    j = gate.judge(ctx())
    assert time.perf_counter() - t0 < 4.0  # 2x gate.timeout_s; it was held for the whole trickle
    assert not j.approve and "gate unavailable: timeout" in j.reason


def test_jev_llm_prefilter_spares_the_call(llm_gate, server):
    gate = llm_gate(prefilter=True)
    j = gate.judge(ctx(grip_next=0.0))
    assert not j.approve and j.reason.startswith("prefilter:") and server.requests == []


def test_jev_llm_in_the_loop_accounts_gate_tokens(arm, llm_gate, server):
    server.script(answer(), answer(approve=False, probability=0.2, reason="plan looks stale"))
    result = run(arm, ListModel([plan(dx=0.001)]), llm_gate(), step_limit=3 * H)
    # Plan 1: a segment, an approved segment, a rejection at step 10; plan 2 runs to the limit.
    assert result.model_calls == 2 and result.reused_steps == H
    assert (result.gate_calls, result.gate_approvals) == (2, 1)
    assert result.gate_usage.input_tokens == 800 and result.gate_usage.calls == 2
    assert result.gate_seconds >= result.gate_usage.latency_s > 0


def test_jev_llm_config_errors_name_the_fix(monkeypatch):
    make = plugins.registry().get("gate", "jev_llm")
    with pytest.raises(ValueError, match="set gate.model"):
        make()
    monkeypatch.delenv("ROBOICL_GATE_KEY", raising=False)
    with pytest.raises(ValueError, match=r"\$ROBOICL_GATE_KEY is not set"):
        make(model="openai/gpt-4.1-nano", api_key_env="ROBOICL_GATE_KEY")
    with pytest.raises(ValueError, match="response_format"):
        make(model="openai/x", api_key="k", response_format="yaml")


# ---- configuration ---------------------------------------------------------------------------------


def composed(*overrides: str) -> dict:
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["run_dir=/tmp/roboicl-test", *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


def test_experiment_config_compares_replanning_with_gating():
    from roboicl_core.evaluate import fingerprint, make_gate
    from roboicl_core.settings import resolve

    reg = plugins.registry()
    pure = resolve(composed("experiment=jev_gate", "gate=none"), reg)
    gated = resolve(composed("experiment=jev_gate", "gate=jev"), reg)
    for s in (pure, gated):
        assert s.embodiment == "bimanual" and [t.name for t in s.tasks] == ["pick_by_language", "stack_by_language"]
        e = s.episode
        assert (e.horizon, e.plan_rows, e.max_reused_segments, e.slots, s.shots) == (5, 20, 1, 25, 0)
        assert s.model == "scripted" and s.model_options["latency_s"] > 0 and s.model_options["noise_m"] > 0
    assert isinstance(make_gate(pure), NoGate)
    jev_gate = make_gate(gated)
    assert jev_gate.name == "jev" and jev_gate.threshold == 0.7
    assert fingerprint(pure) != fingerprint(gated)


def test_defaults_keep_pure_replanning_and_old_fingerprints():
    from roboicl_core.evaluate import fingerprint
    from roboicl_core.settings import resolve

    s = resolve(composed(), plugins.registry())
    assert s.gate == "none" and s.episode.plan_rows is None and s.episode.max_reused_segments is None
    assert "plan_rows" not in json.dumps(dataclasses.asdict(s)["gate_options"])
    with_plan = resolve(composed("plan_rows=20"), plugins.registry())
    assert fingerprint(with_plan) != fingerprint(s)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (("plan_rows=3", "horizon=5"), "plan_rows=3 is shorter than the executed segment horizon=5"),
        (("plan_rows=0",), "plan_rows=0 is not valid"),
        (("plan_rows=60",), "act tool's limit"),
        (("max_reused_segments=0",), "max_reused_segments=0 is not valid"),
    ],
)
def test_bad_reuse_knobs_are_refused(overrides, match):
    from roboicl_core.settings import ConfigError, resolve

    with pytest.raises(ConfigError, match=match):
        resolve(composed(*overrides), plugins.registry())


def test_comparison_tables_count_calls_saved_and_pair_wall_time():
    from roboicl_jev.report import comparison, table3, table7

    def row(layout, success, calls, wall, gate_calls=0, reused=0):
        return {"task": "pick", "layout": layout, "success": success, "score": 100.0 * success, "steps": 50,
                "model_calls": calls, "api_seconds": calls * 0.5, "tokens_in": 1000 * calls, "tokens_out": 10 * calls,
                "tokens_estimated": True, "gate_calls": gate_calls, "gate_approvals": gate_calls // 2,
                "reused_steps": reused, "gate_seconds": 0.001 * gate_calls, "wall_seconds": wall}

    results = {"none": [row(0, True, 10, 20.0), row(1, False, 20, 40.0), row(2, True, 10, 10.0)],
               "jev": [row(0, True, 6, 12.0, 4, 10), row(1, True, 8, 9.0, 6, 15), row(2, False, 9, 30.0, 5, 5)]}
    comp = comparison(results, "none")
    jev = comp["pick"]["conditions"]["jev"]
    assert jev["model_calls"] == 23 and jev["calls_saved"] == pytest.approx(1 - 23 / 40)
    assert (jev["gate_calls"], jev["reused_steps"]) == (15, 30)
    assert jev["paired_wall"] == (20.0, 12.0, 1)  # only layout 0 succeeded in both
    assert jev["gate_ms_per_call"] == pytest.approx(1.0)
    assert "| pick | 2/3 | 2/3 | 20.0/12.0 (n=1) |" in table3(comp, "none")
    assert "| 15 / 30 |" in table7(comp) and "| 43% |" in table7(comp)
