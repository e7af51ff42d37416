import json
from dataclasses import replace

import pytest

from roboicl_core.artifacts import write_blobs
from roboicl_core.demos import build_train_bundle
from roboicl_core.grammar import END_OF_REFERENCE, ImagePart, TextPart, ToolCall, ToolResult, UserMessage
from roboicl_core.instructions import act_tool
from roboicl_core.memory import SELECTORS
from roboicl_core.requests import ImageBudgetError, RequestBuilder, prefix_is_stable
from roboicl_core.types import Exchange, Interaction, InvalidActionReceipt
from tests.support import icl_helpers as h


def make_builder(spec, *, train=None, calib=True, selector="anchored", slots=5, max_steps=700, horizon=15,
                 cap=50, task=None):
    return RequestBuilder(
        spec, task or h.toy_task(spec, max_steps), horizon, train=train,
        runtime_calibration=h.calibration() if calib else None, selector=SELECTORS[selector](),
        slots=slots, max_steps=max_steps, image_cap=cap,
    )


def texts(message):
    return [p.text for p in message.parts if isinstance(p, TextPart)]


@pytest.fixture(scope="module")
def two_shot():
    spec = h.bimanual_spec()
    trajs = [h.trajectory(spec, 120, source_id=f"src-{k}", seed=k) for k in range(2)]
    return spec, build_train_bundle(trajs, spec, 15, 5)


# ---- order and content ---------------------------------------------------------------------------


def test_zero_shot_prefix_is_task_then_runtime_calibration():
    spec = h.bimanual_spec()
    b = make_builder(spec)
    assert len(b.prefix) == 2
    task_msg, cal_msg = b.prefix
    assert texts(task_msg)[0].startswith("TASK:\nPut the bottles into the dustbin.\n\nOFFICIAL DESCRIPTION:")
    assert "OFFICIAL SCORING:\n- Score 50: one bottle in the bin\n- Score 100: both bottles in the bin" in texts(task_msg)[0]
    cal = json.loads(texts(cal_msg)[0])
    assert cal["head_camera_calibration"]["source"] == "TEST_RUNTIME"
    assert cal["head_camera_calibration"]["intrinsic_matrix"][0] == [288.13, 0, 4]
    assert cal_msg.parts[-1].cache_mark and not task_msg.marked
    compact = json.dumps(cal, separators=(",", ":"), ensure_ascii=False)
    assert texts(cal_msg)[0] == compact


def test_train_prefix_order_and_paper_request_shape(two_shot):
    spec, bundle = two_shot
    b = make_builder(spec, train=bundle)
    first = b.prefix[0]
    kinds = [p.__class__.__name__ for p in first.parts]
    assert kinds == ["TextPart", "TextPart", "TextPart", "ImagePart", "TextPart"]
    task, cal, state, _, end = first.parts
    assert task.text.startswith("TASK:")
    assert json.loads(cal.text)["applies_to"] == "all TRAIN episodes"
    assert json.loads(state.text)["source"] == "TRAIN" and list(json.loads(state.text))[:2] == ["source", "observation_step"]
    assert end.text == '<OBSERVATION_END step="0"/>'
    assert texts(b.prefix[-2]) == [END_OF_REFERENCE]
    assert json.loads(texts(b.prefix[-1])[0])["head_camera_calibration"]["source"] == "TEST_RUNTIME"
    marked = [i for i, m in enumerate(b.prefix) if isinstance(m, UserMessage) and m.marked]
    assert marked == [len(b.prefix) - 1]  # TRAIN observations carry no marks of their own
    # each TRAIN call is followed by its synthetic receipt and its result observation
    for i, m in enumerate(b.prefix):
        if isinstance(m, ToolCall):
            assert m.call_id.startswith("train_") and isinstance(b.prefix[i + 1], ToolResult)
            assert json.loads(b.prefix[i + 1].output)["source"] == "TRAIN"
            assert texts(b.prefix[i + 2])[-1].startswith("<OBSERVATION_END")
    boundary = [t for m in b.prefix if isinstance(m, UserMessage) for t in texts(m) if "episode_boundary" in t]
    assert len(boundary) == 1 and '"omitted_action_interval":[null,null]' in boundary[0]

    its = h.chain(spec, h.paper_boundaries())
    req = b.build(its, its[-1].end_observation, [])
    assert req.image_count == 30  # 2 x 5 x 2 TRAIN + 10 LIVE, as in the released request
    assert sum(isinstance(m, ToolCall) for m in req.messages) == 15
    last = req.messages[-1]
    assert texts(last)[-1] == '<OBSERVATION_END step="687"/>' and not last.marked


def test_live_state_json_and_default_separators():
    spec = h.bimanual_spec()
    its = h.chain(spec, [0, 15])
    req = make_builder(spec).build(its, its[-1].end_observation, [])
    state_text = texts(req.messages[req.prefix_length])[0]
    data = json.loads(state_text)
    assert list(data) == ["observation_step", "robot_state"]
    assert list(data["robot_state"])[:3] == ["left_arm_joint_state", "left_ee_joint_state", "left_ee_pose"]
    assert '": ' in state_text and ", " in state_text


def test_rejection_stays_in_tail_then_joins_the_next_chunk():
    spec = h.bimanual_spec()
    b = make_builder(spec)
    its = h.chain(spec, [0, 15, 30])
    current = its[-1].end_observation
    rejected = Exchange(h.act_call(spec, "call_bad", 15, "too big"),
                        InvalidActionReceipt(30, "row 3 exceeds 0.03 m").to_json())
    notice = '{"error": "no_valid_act_call"}'
    req = b.build(its, current, [rejected, notice])
    tail = req.messages[-3:]
    assert isinstance(tail[0], ToolCall) and tail[0].call_id == "call_bad"
    assert isinstance(tail[1], ToolResult) and json.loads(tail[1].output)["error"] == "invalid_action_tensor"
    assert texts(tail[2]) == [notice]
    assert texts(req.messages[-4])[-1] == '<OBSERVATION_END step="30"/>'  # tail follows the current view
    assert req.image_count == 3  # the rejection allocated no observation

    executed = Exchange(h.act_call(spec, "call_ok", 15, "smaller"), h.receipt(30, 45, 15))
    end = h.observation(spec, 45)
    joined = Interaction(30, 45, (rejected, executed), current, end, "smaller", 15, 15, notices=(notice,))
    req2 = b.build([*its, joined], end, [])
    ids = [m.call_id for m in req2.messages if isinstance(m, ToolCall)]
    assert ids[-2:] == ["call_bad", "call_ok"]
    assert texts(req2.messages[-1])[-1] == '<OBSERVATION_END step="45"/>'
    assert req2.image_count == 4


# ---- cache marks and prefix stability ---------------------------------------------------------------


def simulate(builder, spec, boundaries, reject_every=4):
    """Requests as an episode produces them: one per commit, plus rejections from the same view."""
    obs = {s: h.observation(spec, s) for s in boundaries}
    committed, requests = [], []
    for k, (s, e) in enumerate(zip(boundaries[:-1], boundaries[1:])):
        requests.append(builder.build(committed, obs[s], []))
        exchanges = []
        if k % reject_every == 1:
            bad = Exchange(h.act_call(spec, f"bad_{s}", 15, "x"), InvalidActionReceipt(s, "bound").to_json())
            exchanges.append(bad)
            requests.append(builder.build(committed, obs[s], [bad]))
        ok = Exchange(h.act_call(spec, f"ok_{s}", 15, f"n{s}"), h.receipt(s, e, 15))
        committed.append(Interaction(s, e, (*exchanges, ok), obs[s], obs[e], f"n{s}", 15, e - s))
    requests.append(builder.build(committed, obs[boundaries[-1]], []))
    return requests


@pytest.mark.parametrize("selector", ["anchored", "first_recent", "full", "none"])
def test_consecutive_requests_share_a_byte_identical_prefix(selector, two_shot):
    spec, bundle = two_shot
    b = make_builder(spec, train=bundle if selector == "anchored" else None, selector=selector,
                     slots=5 if selector != "full" else 25, max_steps=700)
    boundaries = h.paper_boundaries() if selector != "full" else list(range(0, 181, 15))
    reqs = simulate(b, spec, boundaries)
    for prev, nxt in zip(reqs, reqs[1:]):
        report = prefix_is_stable(prev, nxt)
        assert report, report.detail
        assert report.compared >= len(b.prefix)
    assert len({r.stable_prefix_hash for r in reqs}) == 1


def test_marks_only_on_prefix_end_and_closed_anchors(two_shot):
    spec, bundle = two_shot
    b = make_builder(spec, train=bundle)
    its = h.chain(spec, h.paper_boundaries())
    req = b.build(its, its[-1].end_observation, [])
    marks = req.mark_indices
    assert marks[0] == len(b.prefix) - 1
    live_marked = [texts(req.messages[i])[-1] for i in marks[1:]]
    assert live_marked == [f'<OBSERVATION_END step="{s}"/>' for s in (15, 148, 283, 433)]
    # the latest (non-anchor) chunk and the tail are never marked
    assert all(not (isinstance(m, UserMessage) and m.marked) for m in req.messages[marks[-1] + 1:])
    assert 0 < req.cacheable_share < 1


def test_a_changed_stable_message_is_detected():
    spec = h.bimanual_spec()
    b = make_builder(spec)
    its = h.chain(spec, [0, 15, 30, 45])
    r1 = b.build(its[:2], its[1].end_observation, [])
    r2 = b.build(its, its[2].end_observation, [])
    assert prefix_is_stable(r1, r2)
    msgs = list(r2.messages)
    i = r1.mark_indices[-1]
    msgs[i] = UserMessage((TextPart("tampered"), *msgs[i].parts[1:]))
    report = prefix_is_stable(r1, replace(r2, messages=tuple(msgs)))
    assert not report and report.first_difference == i


# ---- image budget -----------------------------------------------------------------------------------


def test_budget_zero_shot_b25_is_exactly_50():
    spec = h.bimanual_spec()
    assert make_builder(spec, slots=25).check_budget() == 50
    with pytest.raises(ImageBudgetError, match=r"52 images but image_cap is 50.*B=26.*memory_slots \(B\)"):
        make_builder(spec, slots=26).check_budget()


def test_budget_one_shot_j12_b12_is_48_and_49_with_terminal():
    spec = h.bimanual_spec()
    traj = h.trajectory(spec, 200, source_id="one")
    bundle = build_train_bundle([traj], spec, 15, 12)
    assert make_builder(spec, train=bundle, slots=12).check_budget() == 48
    # the last valid start is 225, so the windows do not touch and the terminal view is extra
    tail = h.trajectory(spec, 250, source_id="tail", bad_rows=[240])
    fallback = build_train_bundle([tail], spec, 15, 12, method="terminal_fallback")
    assert make_builder(spec, train=fallback, slots=12).check_budget() == 49
    with pytest.raises(ImageBudgetError, match=r"TRAIN 24 \(K=1 demonstrations x J=12.*blocks_per_demo \(J\)"):
        make_builder(spec, train=bundle, slots=14).check_budget()


def test_shot_scaling_budget_is_40():
    spec = h.bimanual_spec()
    trajs = [h.trajectory(spec, 120, source_id=f"s{k}", seed=k) for k in range(3)]
    bundle = build_train_bundle(trajs, spec, 15, 5, method="gripper_events")
    assert make_builder(spec, train=bundle, slots=5).check_budget() == 40


def test_unbounded_memory_is_checked_on_every_request():
    spec = h.bimanual_spec()
    b = make_builder(spec, selector="full", slots=5, max_steps=60, horizon=15, cap=6)
    assert b.check_budget() == 5  # T/H + 1 nominal images
    its = h.chain(spec, list(range(0, 61, 10)))  # interruptions made shorter chunks
    with pytest.raises(ImageBudgetError, match="7 images.*image_cap is 6.*memory=anchored"):
        b.build(its, its[-1].end_observation, [])


# ---- tool, instructions, dumps ----------------------------------------------------------------------


def test_act_tool_schema_is_strict_h_by_d_a():
    spec = h.bimanual_spec()
    tool = act_tool(spec, 15)
    acts = tool["parameters"]["properties"]["actions"]
    assert tool["strict"] and tool["parameters"]["additionalProperties"] is False
    assert (acts["minItems"], acts["maxItems"]) == (15, 15)
    assert (acts["items"]["minItems"], acts["items"]["maxItems"]) == (14, 14)
    assert tool["parameters"]["properties"]["execution_note"]["maxLength"] == 400
    assert tool["parameters"]["required"] == ["actions", "execution_note"]
    franka = act_tool(h.franka_spec(), 5)["parameters"]["properties"]["actions"]
    assert (franka["minItems"], franka["items"]["maxItems"]) == (5, 7)


def test_instructions_follow_embodiment_and_task_overrides():
    spec = h.bimanual_spec()
    task = replace(h.toy_task(spec), max_translation_m=0.031)
    text = make_builder(spec, task=task).instructions
    assert "translation norm ≤ 0.031 m" in text and "rotation-vector norm ≤ 0.15 rad" in text
    assert "Predict exactly 15 rows" in text and "25 Hz" in text and "cross the arms" not in text
    assert "uv_mosaic = uv_tile + [8, 0]" in text and "exceeds 0.15 rad" in text
    franka = h.franka_spec()
    ftext = RequestBuilder(
        franka, h.toy_task(franka), 5, train=None, runtime_calibration=None,
        selector=SELECTORS["anchored"](), slots=25, max_steps=300,
    ).instructions
    assert "[dx, dy, dz, rx, ry, rz, gripper]" in ftext and "7 numbers" in ftext
    assert "cross the arms" not in ftext and "TRAIN examples are separate" not in ftext
    assert "uv_mosaic" not in ftext  # no calibration given, no projection rule


def test_per_episode_train_calibrations_when_they_differ():
    spec = h.bimanual_spec()
    trajs = [h.trajectory(spec, 80, source_id="c0", seed=0),
             h.trajectory(spec, 80, source_id="c1", seed=1, calib=h.calibration(shift=0.1))]
    bundle = build_train_bundle(trajs, spec, 5, 3)
    blocks = [json.loads(p.text) for p in make_builder(spec, train=bundle, horizon=5).prefix[0].parts[1:3]]
    assert [c["applies_to_call_id_prefix"] for c in blocks] == [f"train_{e.episode_id}_" for e in bundle.episodes]


def test_train_horizon_must_match():
    spec = h.bimanual_spec()
    bundle = build_train_bundle([h.trajectory(spec, 80, source_id="h")], spec, 5, 3)
    with pytest.raises(ValueError, match="H=5 but this episode uses H=15"):
        make_builder(spec, train=bundle, horizon=15)


def test_to_json_stores_each_blob_once(tmp_path, two_shot):
    spec, bundle = two_shot
    b = make_builder(spec, train=bundle)
    its = h.chain(spec, h.paper_boundaries())
    req = b.build(its, its[-1].end_observation, [])
    write_blobs(req.images(), tmp_path)
    dump = req.to_json()
    json.dumps(dump)
    images = [p for m in dump["messages"] if "parts" in m for p in m["parts"] if p["type"] == "image"]
    assert len(images) == req.image_count == 30
    assert set(images[0]) >= {"sha256", "bytes"} and "jpeg" not in images[0]
    files = sorted(tmp_path.glob("*.jpg"))
    assert len(files) == len({i["sha256"] for i in images})
    for i in images[:3]:
        assert (tmp_path / f"{i['sha256']}.jpg").stat().st_size == i["bytes"]
    mtimes = [f.stat().st_mtime_ns for f in files]
    write_blobs(req.images(), tmp_path)
    assert [f.stat().st_mtime_ns for f in sorted(tmp_path.glob("*.jpg"))] == mtimes
    assert all(isinstance(p, ImagePart) for p in req.images())


def test_config_time_budget_check():
    from roboicl_core.requests import check_image_budget

    assert check_image_budget(shots=0, blocks_per_demo=12, slots=25, image_cap=50, max_shown=25) == 50
    assert check_image_budget(shots=1, blocks_per_demo=12, slots=12, image_cap=50, max_shown=12,
                              terminal_observations=1) == 49
    assert check_image_budget(shots=3, blocks_per_demo=5, slots=5, image_cap=50, max_shown=5) == 40
    with pytest.raises(ImageBudgetError, match=r"54 images.*K=2 demonstrations x J=12.*blocks_per_demo"):
        check_image_budget(shots=2, blocks_per_demo=12, slots=3, image_cap=50, max_shown=3)
