import json

import pytest

from roboicl_core import plugins
from roboicl_core.contracts import MemorySelector
from roboicl_core.grammar import UserMessage
from roboicl_core.memory import (
    SELECTORS,
    AnchoredSelector,
    FirstRecentSelector,
    anchor_schedule,
)
from roboicl_core.requests import RequestBuilder
from tests.support import icl_helpers as h


def intervals(interactions, indices):
    return [(interactions[j].start_step, interactions[j].end_step) for j in indices]


def live_steps(request):
    """Steps of LIVE observation messages, in order."""
    out = []
    for m in request.messages[request.prefix_length:]:
        if isinstance(m, UserMessage) and m.parts and m.parts[0].text.startswith('{"observation_step"'):
            out.append(json.loads(m.parts[0].text)["observation_step"])
    return out


def gaps(request):
    out = []
    for m in request.messages[request.prefix_length:]:
        if isinstance(m, UserMessage) and m.parts[0].text.startswith("<TRAJECTORY_GAP>"):
            out.append(json.loads(m.parts[0].text[len("<TRAJECTORY_GAP>"):-len("</TRAJECTORY_GAP>")]))
    return out


def builder(spec, selector, slots, max_steps=700, horizon=15):
    return RequestBuilder(
        spec, h.toy_task(spec, max_steps), horizon, train=None, runtime_calibration=None,
        selector=selector, slots=slots, max_steps=max_steps,
    )


def test_anchor_schedule_matches_paper_and_reference():
    assert anchor_schedule(700, 5) == (0, 140, 280, 420)
    assert anchor_schedule(1050, 12) == (0, 87, 175, 262, 350, 437, 525, 612, 700, 787, 875)
    assert anchor_schedule(700, 1) == ()
    assert anchor_schedule(3, 5) == (0, 1)  # 0,0,1,1 deduplicated by value
    with pytest.raises(ValueError, match="B=0"):
        anchor_schedule(700, 0)


def test_paper_worked_example_t700_b5():
    spec = h.bimanual_spec()
    its = h.chain(spec, h.paper_boundaries())
    sel = AnchoredSelector().select(its, 687, 700, 5)
    assert intervals(its, sel.shown) == [(0, 15), (133, 148), (268, 283), (418, 433), (672, 687)]
    assert intervals(its, sel.stable) == [(0, 15), (133, 148), (268, 283), (418, 433)]

    req = builder(spec, AnchoredSelector(), 5).build(its, its[-1].end_observation, [])
    assert live_steps(req) == [0, 15, 133, 148, 268, 283, 418, 433, 672, 687]
    assert req.image_count == 10
    g = gaps(req)
    assert [x["omitted_action_interval"] for x in g] == [[15, 133], [148, 268], [283, 418], [433, 672]]
    # The reference format: one entry per omitted chunk, its execution note verbatim.
    first = g[0]["summary"]["chunks"]
    omitted = [it for it in its if 15 <= it.start_step and it.end_step <= 133]
    assert g[0]["summary"] == {"chunks": first} and len(first) == len(omitted) > 3
    assert [c["execution"]["execution_note"] for c in first] == [it.execution_note for it in omitted]
    assert first[-1]["action_interval"] == [120, 133]
    assert first[-1]["execution"]["controller_interrupted"] is True
    assert all(x["source"] == "LIVE" and x["reason"] == "compressed_history" for x in g)

    # memory.gap_chunks=3: a gap over many chunks counts them all and lists the latest three.
    bounded = gaps(builder(spec, AnchoredSelector(gap_chunks=3), 5).build(its, its[-1].end_observation, []))
    summary = bounded[0]["summary"]
    assert summary["omitted_chunks"] == summary["earlier_chunks_not_listed"] + 3 == len(omitted)
    assert summary["executed_steps"] == sum(it.executed_steps for it in omitted)
    assert summary["controller_interruptions"] >= 1
    assert summary["chunks"] == first[-3:]


def test_latest_that_is_an_anchor_is_shown_once():
    spec = h.bimanual_spec()
    its = h.chain(spec, h.paper_boundaries())
    upto = [it for it in its if it.end_step <= 148]
    sel = AnchoredSelector().select(upto, 148, 700, 5)
    assert intervals(upto, sel.shown) == [(0, 15), (133, 148)]
    req = builder(spec, AnchoredSelector(), 5).build(upto, upto[-1].end_observation, [])
    assert live_steps(req) == [0, 15, 133, 148]  # current observation not repeated


def test_one_chunk_can_hold_several_anchors_when_t_over_b_is_below_h():
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 106, 15)))  # 7 chunks of 15
    sel = AnchoredSelector().select(its, 105, 100, 10)  # anchors every 10 steps
    assert intervals(its, sel.shown) == [(0, 15), (15, 30), (30, 45), (45, 60), (60, 75), (75, 90), (90, 105)]
    assert len(sel.stable) == 6  # 9 anchors land in 6 chunks


def test_adjacent_retained_chunks_share_one_boundary_observation():
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 61, 15)))
    req = builder(spec, SELECTORS["full"](), 5, max_steps=100).build(its, its[-1].end_observation, [])
    assert live_steps(req) == [0, 15, 30, 45, 60]
    assert gaps(req) == []


def test_unrecorded_intervals_merge_into_the_gap():
    spec = h.bimanual_spec()
    a = h.chain(spec, [0, 15, 30])
    b = h.chain(spec, [40, 55, 70])  # steps 30..40 were never committed
    its = a + b
    req = builder(spec, FirstRecentSelector(), 2, max_steps=100).build(its, its[-1].end_observation, [])
    (gap,) = gaps(req)
    assert gap["omitted_action_interval"] == [15, 55]
    entries = gap["summary"]["chunks"]
    assert entries[1] == {"action_interval": [30, 40], "reason": "unrecorded_interval"}
    assert [e["action_interval"] for e in entries] == [[15, 30], [30, 40], [40, 55]]


def test_first_recent_keeps_first_and_latest_b_minus_1():
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 301, 15)))  # 20 chunks
    sel = FirstRecentSelector().select(its, 300, 700, 12)
    assert sel.shown == (0, *range(9, 20)) and sel.stable == (0,)
    assert len(sel.shown) == 12
    assert FirstRecentSelector().select(its[:3], 45, 700, 12).shown == (0, 1, 2)


def test_full_and_none():
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 91, 15)))
    assert SELECTORS["full"]().select(its, 90, 700, 5).shown == tuple(range(6))
    assert SELECTORS["none"]().select(its, 90, 700, 5).shown == ()
    req = builder(spec, SELECTORS["none"](), 5).build(its, its[-1].end_observation, [])
    assert live_steps(req) == [90] and req.image_count == 1
    assert [g["omitted_action_interval"] for g in gaps(req)] == [[0, 90]]


def test_selectors_registry_and_protocol():
    assert set(SELECTORS) == {"anchored", "anchored_append", "first_recent", "full", "none"}
    for name, factory in SELECTORS.items():
        sel = factory()
        assert isinstance(sel, MemorySelector) and sel.name == name
    assert SELECTORS["anchored"]().max_shown(25) == 25
    assert SELECTORS["full"]().max_shown(25) is None
    with pytest.raises(ValueError, match=r"memory=anchored takes no option slots\. Known options: gap_chunks=None"):
        plugins.registry().get("memory", "anchored")(slots=3)


def test_zero_length_interactions_are_never_committed():
    spec = h.bimanual_spec()
    its = h.chain(spec, [0, 15, 30])
    bad = its[1].__class__(**{**its[1].__dict__, "end_step": 15})
    with pytest.raises(AssertionError, match="positive-length"):
        AnchoredSelector().select([its[0], bad], 15, 700, 5)


def test_selection_is_pure():
    spec = h.bimanual_spec()
    its = h.chain(spec, h.paper_boundaries())
    before = [(i.start_step, i.end_step, i.exchanges) for i in its]
    for _ in range(2):
        AnchoredSelector().select(its, 687, 700, 5)
    assert [(i.start_step, i.end_step, i.exchanges) for i in its] == before


def _text_chars(request) -> int:
    from roboicl_core.grammar import TextPart

    return sum(len(p.text) for m in request.messages if isinstance(m, UserMessage)
               for p in m.parts if isinstance(p, TextPart))


def test_request_text_is_flat_in_t_for_the_anchored_selector_with_a_bounded_gap_listing():
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 5001, 15)))
    b = builder(spec, AnchoredSelector(gap_chunks=3), 5, max_steps=5000)

    def at(step):
        upto = [it for it in its if it.end_step <= step]
        request = b.build(upto, upto[-1].end_observation, [])
        return _text_chars(request), gaps(request)

    (after_last_anchor, _), (late, late_gaps) = at(4100), at(5000)
    # 60 more omitted chunks after the last anchor (4000) add almost nothing: gap summaries count
    # what they omit and list only the latest chunks. (Listing every chunk, the default and the
    # reference format, grows the text by about 300 characters per chunk.)
    assert late <= 1.10 * after_last_anchor, (after_last_anchor, late)
    assert max(len(json.dumps(g)) for g in late_gaps) < 1500
    assert sum(g["summary"]["omitted_chunks"] for g in late_gaps) > 250


def test_anchored_append_extends_the_previous_request_between_compactions():
    from roboicl_core.memory import SELECTORS, AnchoredAppendSelector
    from roboicl_core.prompt_cache import request_fingerprint, shared_prefix_tokens

    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 700, 15)))
    selector = SELECTORS["anchored_append"](tail=5)
    assert isinstance(selector, AnchoredAppendSelector) and selector.max_images(5) == 2 * 4 + 6
    b = builder(spec, selector, 5)
    requests = [b.build(its[: n + 1], its[n].end_observation, []) for n in range(len(its))]
    full_prefix = 0
    for n in range(1, len(requests)):
        prev, new = request_fingerprint(requests[n - 1]), request_fingerprint(requests[n])
        shared = shared_prefix_tokens(prev, new)
        if n % 5:  # no compaction: everything the previous request held is a prefix of this one
            assert shared >= sum(t for _, t in prev) - sum(t for _, t in prev[-2:]), n
            full_prefix += 1
        sel = selector.select(its[: n + 1], its[n].end_step, 700, 5)
        assert set(range((n // 5) * 5, n + 1)) <= set(sel.shown)  # the tail since the compaction
        assert set(AnchoredSelector().select(its[: n + 1], its[n].end_step, 700, 5).shown) - {n} <= set(sel.shown)
    assert full_prefix >= 0.75 * (len(requests) - 1)
    with pytest.raises(ValueError, match="memory.tail"):
        AnchoredAppendSelector(tail=0)


def test_anchored_append_compacts_to_fit_the_live_image_room_and_stays_append_only_between():
    from roboicl_core.memory import AnchoredAppendSelector, fit_to_images, shown_images
    from roboicl_core.prompt_cache import request_fingerprint, shared_prefix_tokens

    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 700, 15)))
    b = builder(spec, AnchoredAppendSelector(tail=20), 5, max_steps=700)
    b.selector = fit_to_images(AnchoredAppendSelector(tail=20), 12)  # room for 12 LIVE images
    assert b.selector.max_images(5) == 12 and AnchoredSelector().max_images(5) == 10
    requests = [b.build(its[: n + 1], its[n].end_observation, []) for n in range(len(its))]
    appended = compactions = 0
    for n in range(1, len(requests)):
        sel = b.selector.select(its[: n + 1], its[n].end_step, 700, 5)
        assert shown_images(its, sel.shown, its[n].end_step) <= 12 == b.selector.images
        assert len(live_steps(requests[n])) == shown_images(its, sel.shown, its[n].end_step)
        assert sel == b.selector.select(its[: n + 1], its[n].end_step, 700, 5)  # a pure function
        prev, new = request_fingerprint(requests[n - 1]), request_fingerprint(requests[n])
        if shared_prefix_tokens(prev, new) >= sum(t for _, t in prev) - sum(t for _, t in prev[-2:]):
            appended += 1
        else:
            compactions += 1
    assert appended > 2 * compactions > 0  # mostly appends; compacting only when the room runs out
    assert fit_to_images(AnchoredSelector(), 12).max_images(5) == 10  # other selectors are untouched
