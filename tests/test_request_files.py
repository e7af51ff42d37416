"""Request files are stored as deltas against the episode's previous request and read back as sent."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from roboicl_core.request_files import RequestFileError, compact, expand, read_request, read_requests


def _request(step, messages, instructions="You control the arm.", tool=None):
    return {"format": "roboicl.request.v1", "step": step, "stable_prefix_hash": f"h{len(messages)}",
            "meta": {"shown": list(range(len(messages)))}, "instructions": instructions,
            "tool": tool or {"name": "act"}, "messages": messages}


def _write(tmp_path, requests):
    (tmp_path / "requests").mkdir(exist_ok=True)
    previous = None
    for index, request in requests:
        stored = compact(previous, request)
        (tmp_path / "requests" / f"{index:04d}.json").write_text(json.dumps(stored, separators=(",", ":")))
        previous = (index, request)


message = st.fixed_dictionaries({"role": st.sampled_from(["user", "assistant"]), "text": st.text(max_size=8)})


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.lists(message, max_size=6), st.booleans()), min_size=1, max_size=6))
def test_every_stored_request_reads_back_exactly_as_sent(tmp_path_factory, plan):
    tmp = tmp_path_factory.mktemp("ep")
    requests, messages = [], []
    for i, (new, reword) in enumerate(plan):
        messages = messages[: len(messages) // 2] + new  # memory drops some, the call adds some
        requests.append((i, _request(10 * i, list(messages), "Reworded." if reword else "You control the arm.")))
    _write(tmp, requests)
    back = read_requests(tmp)
    assert back == dict(requests)
    assert all(list(back[i]) == list(r) for i, r in requests)  # the key order as sent, too
    last, want = requests[-1]
    assert read_request(tmp, last) == want


def test_a_later_request_stores_only_what_changed(tmp_path):
    shared = [{"role": "user", "text": "x" * 500} for _ in range(20)]
    first = _request(0, shared + [{"role": "user", "text": "now 0"}], instructions="i" * 5000)
    second = _request(10, shared + [{"role": "user", "text": "now 10"}], instructions="i" * 5000)
    stored = compact((0, first), second)
    assert stored["delta"] == {"base": 0, "same": ["instructions", "tool"], "kept_messages": 20}
    assert stored["messages"] == [{"role": "user", "text": "now 10"}] and "instructions" not in stored
    assert stored["step"] == 10 and stored["stable_prefix_hash"] == "h21"  # scalars stay readable alone
    assert len(json.dumps(stored)) < len(json.dumps(second)) / 10
    assert expand(first, stored) == second
    assert compact(None, first) is first  # the first request of an episode is stored whole


def test_a_delta_without_its_base_is_a_clear_error(tmp_path):
    _write(tmp_path, [(0, _request(0, [{"role": "user", "text": "a"}])),
                      (1, _request(5, [{"role": "user", "text": "a"}, {"role": "user", "text": "b"}]))])
    (tmp_path / "requests" / "0000.json").write_text('{"instructions": "cut he')  # an interrupted write
    with pytest.raises(RequestFileError, match="0000.json"):
        read_request(tmp_path, 1)
    assert read_requests(tmp_path) == {}  # neither is readable: the delta depends on the broken base
    with pytest.raises(RequestFileError, match="needs that request"):
        expand(None, {"delta": {"base": 0, "kept_messages": 1}, "messages": []})
