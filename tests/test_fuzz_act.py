"""Fuzzing the act path: whatever a model sends, nothing crashes and the robot never moves on it.

Three layers are fuzzed with hypothesis, each against an independent oracle of what a valid call is:

* ``parse_act`` alone (arbitrary JSON, near-misses of the right shape, raw text and mutations,
  huge literals, NaN/Infinity, unicode and lone surrogates, deep nesting, oversized payloads,
  arguments that are not even a string): a valid call becomes an ``ActionChunk`` unchanged, anything
  else an ``InvalidActionReceipt`` with a reason;
* the provider reply parsers of ``model=litellm`` (tool calls with any name, argument type, count);
* the whole episode loop on a real MuJoCo arm: an invalid call is a zero-step receipt, the arm's
  joints are exactly where they were at the next request, and that request shows the reason.

Each test prints how many cases it ran (shown even under pytest's output capture).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roboicl_core.episode import EpisodeSettings, NullRecorder, run_episode
from roboicl_core.grammar import MAX_NOTE_CHARS
from roboicl_core.memory import SELECTORS
from roboicl_core.provider_kit import parse_chat_reply, parse_responses_reply
from roboicl_core.types import ActCall, ActionChunk, InvalidActionReceipt, ModelReply, Usage
from roboicl_core.validation import BOUND_TOLERANCE, MAX_ARGUMENT_CHARS, parse_act
from tests.support.toy_arm import REACH_TASK, TOY_ARM_SPEC, ToyArm

H = 5
SPEC = TOY_ARM_SPEC
D_A = SPEC.action_dim
# Fixed seeds and no example database: the same cases run everywhere and nothing is written to the repo.
FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.large_base_example])


# --------------------------------------------------------------------------------------------------
# Building argument text, including literals json.dumps cannot produce
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Raw:
    """A JSON fragment written verbatim (``1e999``, ``NaN``, a 5000-digit integer, a lone surrogate)."""

    text: str


def render(value) -> str:
    if isinstance(value, Raw):
        return value.text
    if isinstance(value, dict):
        return "{" + ",".join(f"{json.dumps(k)}:{render(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ",".join(render(v) for v in value) + "]"
    return json.dumps(value)


def valid_rows(h: int = H) -> list[list[float]]:
    return [[0.01, 0.0, -0.005, 0.0, 0.02, 0.0, 1.0] for _ in range(h)]


# --------------------------------------------------------------------------------------------------
# The oracle: what a valid act call is, written independently of parse_act
# --------------------------------------------------------------------------------------------------


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _encodable(text: str) -> bool:
    return not any(0xD800 <= ord(c) <= 0xDFFF for c in text)


def oracle_valid(arguments) -> bool:
    if isinstance(arguments, (bytes, bytearray)):
        try:
            arguments = arguments.decode("utf-8")
        except UnicodeDecodeError:
            return False
    if not isinstance(arguments, str) or len(arguments) > MAX_ARGUMENT_CHARS or not _encodable(arguments):
        return False
    seen_duplicate = False

    def pairs(items):
        nonlocal seen_duplicate
        keys = [k for k, _ in items]
        seen_duplicate |= len(keys) != len(set(keys))
        return dict(items)

    try:
        payload = json.loads(arguments, object_pairs_hook=pairs)
    except (ValueError, RecursionError, OverflowError, MemoryError):
        return False
    if seen_duplicate or not isinstance(payload, dict) or set(payload) != {"actions", "execution_note"}:
        return False
    note, rows = payload["execution_note"], payload["actions"]
    if not isinstance(note, str) or len(note) > MAX_NOTE_CHARS or not _encodable(note):
        return False
    if not isinstance(rows, list) or len(rows) != H:
        return False
    for row in rows:
        if not isinstance(row, list) or len(row) != D_A or not all(_is_number(v) for v in row):
            return False
        try:
            vals = [float(v) for v in row]
        except OverflowError:
            return False
        if not all(math.isfinite(v) for v in vals):
            return False
        if not 0.0 <= vals[6] <= 1.0:
            return False
        if math.hypot(*vals[:3]) > SPEC.max_translation_m + BOUND_TOLERANCE:
            return False
        if math.hypot(*vals[3:6]) > SPEC.max_rotation_rad + BOUND_TOLERANCE:
            return False
    return True


# --------------------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------------------

huge_literals = st.sampled_from([
    "1e999", "-1e999", "1e309", "NaN", "Infinity", "-Infinity", "9" * 5000, "1" + "0" * 400,
    "-" + "9" * 4400, "1e-400", "0." + "0" * 500 + "1", "123456789012345678901234567890",
]).map(Raw)
lone_surrogates = st.sampled_from(['"\\ud800"', '"a\\udfffb"', '"\\u0000"', '"\\ud83e\\udd16"']).map(Raw)

json_scalars = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
                | st.text(max_size=20) | huge_literals | lone_surrogates)
any_json = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=40,
)

# Mostly numbers inside the bounds, so that near-misses reach the per-number and per-row checks.
in_bounds = st.floats(-0.017, 0.017, allow_nan=False)
cell = st.one_of(
    in_bounds, in_bounds, in_bounds, in_bounds, st.integers(-1, 1),
    st.floats(allow_nan=True, allow_infinity=True), huge_literals, st.booleans(), st.none(),
    st.text(max_size=4), st.lists(in_bounds, max_size=2), st.just(0.03), st.just(0.0300001),
)
gripper = st.one_of(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.sampled_from([-0.0, 1.0000001, -1e-9, 2, 1]),
                    huge_literals, st.text(max_size=3))
notes = st.one_of(
    st.text(max_size=60),
    st.text(alphabet=st.characters(codec="utf-8"), min_size=MAX_NOTE_CHARS - 3, max_size=MAX_NOTE_CHARS + 3),
    st.sampled_from(["🤖 grasp → lift", "ℌ𝔢𝔩𝔩𝔬", "\u202eevil\u202c", "نقل", "zero\u0000width\u200b", ""]),
)


@st.composite
def row(draw):
    width = draw(st.sampled_from([D_A, D_A, D_A, D_A, D_A - 1, D_A + 1, 0, 14]))
    out = [draw(cell) for _ in range(width)]
    if width == D_A:
        out[6] = draw(gripper)
    return out


@st.composite
def near_miss(draw):
    """The right shape with something wrong (or, sometimes, nothing wrong)."""
    n_rows = draw(st.sampled_from([H, H, H, H, H - 1, H + 1, 0, 50]))
    payload: dict = {}
    fields = draw(st.permutations(["actions", "execution_note", "extra"]))
    for name in fields:
        if name == "actions" and draw(st.integers(0, 9)):
            payload["actions"] = draw(st.one_of(
                st.lists(row(), min_size=n_rows, max_size=n_rows),
                st.just(valid_rows()), any_json,
            ))
        elif name == "execution_note" and draw(st.integers(0, 9)):
            payload["execution_note"] = draw(st.one_of(notes, notes, notes, lone_surrogates, any_json))
        elif name == "extra" and not draw(st.integers(0, 5)):
            payload[draw(st.sampled_from(["extra", "Actions", "reasoning", ""]))] = draw(any_json)
    return render(payload)


@st.composite
def mutated(draw):
    """A valid call's text cut, spliced or with a key repeated: the torn and garbled replies of a real API."""
    text = render({"actions": valid_rows(), "execution_note": draw(notes)})
    how = draw(st.sampled_from(["cut", "insert", "delete", "duplicate", "wrap", "pad"]))
    i = draw(st.integers(0, len(text)))
    if how == "cut":
        return text[:i]
    if how == "insert":
        return text[:i] + draw(st.text(min_size=1, max_size=3)) + text[i:]
    if how == "delete":
        return text[:i] + text[i + draw(st.integers(1, 5)):]
    if how == "duplicate":
        return text[:-1] + ',"execution_note":"again"}'
    if how == "wrap":
        return draw(st.sampled_from(["```json\n{}\n```", "[{}]", '{{"act": {}}}', '"{}"'])).format(text)
    return draw(st.sampled_from([" ", "\n", "\t", "\ufeff"])) * draw(st.integers(1, 3)) + text


@st.composite
def deep(draw, max_depth: int = 300_000):
    depth = draw(st.integers(1, max_depth))
    opener, closer = draw(st.sampled_from([("[", "]"), ('{"a":', "}")]))
    balanced = draw(st.booleans())
    body = opener * depth + "0" + (closer * depth if balanced else "")
    return draw(st.sampled_from([body, '{"actions": ' + body + ', "execution_note": ""}']))


@st.composite
def oversized(draw):
    size = draw(st.integers(MAX_ARGUMENT_CHARS - 50, MAX_ARGUMENT_CHARS + 5000))
    base = render({"actions": valid_rows(), "execution_note": ""})
    how = draw(st.sampled_from(["note", "space", "rows"]))
    if how == "note":
        return base[:-2] + "x" * max(0, size - len(base)) + '"}'
    if how == "space":
        return " " * max(0, size - len(base)) + base
    return json.dumps({"actions": valid_rows(size // 40), "execution_note": ""})


not_a_string = st.one_of(st.binary(max_size=64), st.none(), st.integers(), st.floats(), st.lists(st.integers()),
                         st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
                         st.just(b'{"actions": [], "execution_note": ""}'), st.just(bytearray(b"\xff\xfe")))

# Raw surrogates in the text itself: what a client hands over after decoding ``"\\ud800"`` in a reply.
with_surrogates = st.text(alphabet=st.characters(codec=None, categories=["Cs", "Ll", "Po"]), max_size=6)
raw_surrogate = st.tuples(near_miss(), with_surrogates, st.integers(0, 1000)).map(
    lambda t: t[0][: t[2]] + t[1] + t[0][t[2]:])

arguments = st.one_of(
    near_miss(), near_miss(), near_miss(), mutated(), any_json.map(render), st.text(max_size=200),
    deep(), not_a_string, raw_surrogate,
)


# --------------------------------------------------------------------------------------------------
# Checks shared by the tests
# --------------------------------------------------------------------------------------------------


def check_parse(args) -> bool:
    """parse_act agrees with the oracle; a refusal is a zero-step receipt with a reason. Returns validity."""
    out = parse_act(args, SPEC, H, 7)
    valid = oracle_valid(args)
    if valid:
        assert isinstance(out, ActionChunk), (args, out)
        assert out.rows.shape == (H, D_A) and np.all(np.isfinite(out.rows))
        payload = json.loads(args)
        np.testing.assert_array_equal(out.rows, np.asarray(payload["actions"], dtype=float))  # never rewritten
        assert out.note == payload["execution_note"]
    else:
        assert isinstance(out, InvalidActionReceipt), (args, out)
        receipt = out.to_json()
        assert receipt["executed"] is False and receipt["executed_steps"] == 0 == out.executed_steps
        assert receipt["observation_step"] == 7 and receipt["error"] == "invalid_action_tensor"
        assert receipt["detail"].strip() and len(receipt["detail"]) <= 500
        json.dumps(receipt)  # it can be sent back to the model as is
    return valid


def report(capsys, name: str, cases: int, valid: int) -> None:
    with capsys.disabled():
        print(f"\n[fuzz] {name}: {cases} cases, {cases - valid} refused, {valid} valid, 0 crashes")


# --------------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------------


def test_parse_act_refuses_everything_invalid_without_raising(capsys):
    counts = {"cases": 0, "valid": 0}

    @settings(FUZZ, max_examples=1000)
    @given(arguments)
    def case(args):
        counts["cases"] += 1
        counts["valid"] += check_parse(args)

    case()
    report(capsys, "parse_act", counts["cases"], counts["valid"])
    assert counts["cases"] >= 900 and counts["valid"] > 0  # the generator reaches both outcomes


def test_oversized_payloads_are_refused_before_parsing(capsys):
    counts = {"cases": 0, "valid": 0}

    @settings(FUZZ, max_examples=25)
    @given(oversized())
    def case(args):
        counts["cases"] += 1
        counts["valid"] += check_parse(args)
        if len(args) > MAX_ARGUMENT_CHARS:
            assert "limit" in parse_act(args, SPEC, H, 7).detail

    case()
    report(capsys, "oversized", counts["cases"], counts["valid"])


tool_names = st.sampled_from(["act", "act", "act", "Act", "", "move", "act "])
arg_values = st.one_of(arguments.filter(lambda a: isinstance(a, str)),
                       st.just(render({"actions": valid_rows(), "execution_note": ""})), st.none(), st.integers(),
                       st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@st.composite
def chat_dump(draw):
    calls = [
        draw(st.one_of(
            st.fixed_dictionaries({"id": st.one_of(st.none(), st.text(max_size=8)), "type": st.just("function"),
                                   "function": st.fixed_dictionaries({"name": tool_names,
                                                                      "arguments": arg_values})}),
            st.none(), st.just({}),
        ))
        for _ in range(draw(st.sampled_from([1, 1, 1, 0, 2, 3])))
    ]
    message = {"role": "assistant", "content": draw(st.one_of(st.none(), st.text(max_size=80))),
               "tool_calls": draw(st.sampled_from([calls, calls, None, []]))}
    choice = {"index": 0, "message": draw(st.sampled_from([message, message, None, {}])),
              "finish_reason": draw(st.sampled_from(["tool_calls", "stop", "length", None]))}
    return {"choices": draw(st.sampled_from([[choice], [choice], [], None, [None]]))}


@st.composite
def responses_dump(draw):
    output = []
    for _ in range(draw(st.sampled_from([1, 1, 0, 2]))):
        output.append(draw(st.one_of(
            st.fixed_dictionaries({"type": st.just("function_call"), "name": tool_names,
                                   "call_id": st.one_of(st.none(), st.text(max_size=8)),
                                   "arguments": arg_values}),
            st.fixed_dictionaries({"type": st.just("message"), "content": st.lists(
                st.fixed_dictionaries({"type": st.just("output_text"), "text": st.text(max_size=40)}),
                max_size=2)}),
            st.fixed_dictionaries({"type": st.just("reasoning"), "encrypted_content": st.text(max_size=8)}),
            st.none(), st.integers(),
        )))
    return {"output": output, "status": draw(st.sampled_from(["completed", "incomplete", None]))}


def test_provider_replies_become_a_call_or_a_readable_reason(capsys):
    """The model=litellm parsers hand parse_act only one act call with a string; anything else is a reason."""
    counts = {"cases": 0, "valid": 0}

    def check(parsed):
        call, error = parsed
        assert (call is None) != (error is None)
        if call is None:
            assert isinstance(error, str) and error.strip()
            return
        assert isinstance(call, ActCall) and isinstance(call.arguments, str) and call.call_id
        counts["valid"] += check_parse(call.arguments)

    @settings(FUZZ, max_examples=200)
    @given(chat_dump(), responses_dump())
    def case(chat, responses):
        counts["cases"] += 2
        check(parse_chat_reply(chat))
        check(parse_responses_reply(responses))

    case()
    report(capsys, "provider replies", counts["cases"], counts["valid"])


class FuzzModel:
    """Sends one fuzzed act call, then a valid hold-still chunk; notes what the robot did in between."""

    name = "fuzz"

    def __init__(self, arm: ToyArm, first) -> None:
        self.arm = arm
        self.first = first
        self.seen: list[tuple[int, np.ndarray, list[dict]]] = []  # (step, joints, tool results) per call

    def start_episode(self, info) -> None:
        self.seen.clear()
        self.texts: list[str] = []

    def propose(self, request) -> ModelReply:
        results = [json.loads(m["output"]) for m in request.to_json()["messages"]
                   if m.get("type") == "tool_result"]
        self.seen.append((self.arm.step, self.arm.data.qpos.copy(), results))
        self.texts.append(json.dumps(request.to_json()))
        if len(self.seen) == 1:
            args = self.first
        else:
            rows = np.zeros((H, D_A))
            rows[:, 6] = 1.0
            args = json.dumps({"actions": rows.tolist(), "execution_note": "hold still"})
        return ModelReply(call=ActCall(f"call_{len(self.seen)}", args), usage=Usage(calls=1))


class Receipts(NullRecorder):
    def __init__(self) -> None:
        self.items: list[tuple[int, dict, str]] = []

    def request(self, index, request) -> None:
        pass

    def reply(self, index, reply) -> None:
        pass

    def receipt(self, index, receipt, kind) -> None:
        self.items.append((index, receipt, kind))

    def decision_frame(self, observation) -> None:
        pass

    def step(self, step, progress) -> None:
        pass


class StillCameraArm(ToyArm):
    """The toy arm with its camera frame rendered once: software EGL takes ~80 ms a frame on a shared
    CPU, and what is fuzzed here is the act path, not the picture (joints and IK are all real)."""

    _frame = None

    def render(self):
        if self._frame is None:
            self._frame = super().render()
        return self._frame.copy()


@pytest.fixture(scope="module")
def arm():
    a = StillCameraArm()
    yield a
    a.close()


def test_invalid_calls_never_move_the_robot_in_the_episode_loop(arm, capsys):
    counts = {"cases": 0, "valid": 0}

    @settings(FUZZ, max_examples=150)
    @given(st.one_of(near_miss(), near_miss(), mutated(), any_json.map(render), deep(max_depth=20_000), raw_surrogate,
                     st.just(render({"actions": valid_rows(), "execution_note": "🤖 fine"}))))
    def case(first):
        counts["cases"] += 1
        model = FuzzModel(arm, first)
        rec = Receipts()
        result = run_episode(arm, REACH_TASK, 0, 0, model, SELECTORS["anchored"](),
                             EpisodeSettings(slots=5, step_limit=H, horizon=H, max_corrections=3),
                             recorder=rec, episode_id="fuzz")
        assert result.steps == H  # the episode completed either way
        (step0, q0, _), *later = model.seen
        index, receipt, kind = rec.items[0]
        assert index == 0
        if oracle_valid(first):
            counts["valid"] += 1
            assert kind == "execution"
            return
        assert receipt["executed_steps"] == 0 and receipt["detail"]
        assert result.rejected_calls == 1 and result.executed_chunks == 1
        step1, q1, shown = later[0]
        assert step1 == step0 == 0
        np.testing.assert_array_equal(q1, q0)  # not one substep of motion
        if kind == "no_call":  # arguments that are not text are refused as a whole, never echoed
            assert not _encodable(first) and "no_valid_act_call" in model.texts[1]
        else:
            assert kind == "invalid"
            assert shown == [receipt]  # the next request carries the receipt, reason and all

    case()
    report(capsys, "episode loop", counts["cases"], counts["valid"])


@pytest.mark.parametrize("selector", ["anchored", "none"])
def test_lone_surrogates_are_refused_not_carried_into_later_requests(arm, selector):
    """Regression: a note or argument text with a lone surrogate was accepted or echoed, and a later
    request (token estimate, provider wire) raised UnicodeEncodeError; ``none`` puts notes in gaps."""
    still = render({"actions": valid_rows(), "execution_note": "x"})
    cases = {
        "note": (still.replace('"x"', '"a\\ud800b"'), "invalid"),  # escaped in the text, decoded in the note
        "arguments": (still.replace('"x"', '"\ud800"'), "no_call"),  # a raw surrogate in the text itself
    }
    for label, (first, kind) in cases.items():
        model = FuzzModel(arm, first)
        rec = Receipts()
        result = run_episode(arm, REACH_TASK, 0, 0, model, SELECTORS[selector](),
                             EpisodeSettings(slots=2, step_limit=4 * H, horizon=H), recorder=rec)
        assert result.steps == 4 * H and result.rejected_calls == 1, label
        (_, receipt, got), *_ = rec.items
        assert got == kind and receipt["executed_steps"] == 0 and "surrogate" in receipt["detail"], label
        np.testing.assert_array_equal(model.seen[1][1], model.seen[0][1])
