"""The cache estimate counts only what a provider has already seen, in its granularity."""

from __future__ import annotations

import dataclasses

from roboicl_core.memory import AnchoredSelector
from roboicl_core.prompt_cache import PrefixCacheEstimate, provider_granularity, request_fingerprint
from roboicl_core.requests import message_bytes, message_tokens
from tests.support import icl_helpers as h
from tests.test_memory import builder


def test_openai_granularity():
    assert provider_granularity(1023) == 0
    assert provider_granularity(1024) == 1024
    assert provider_granularity(1151) == 1024 and provider_granularity(1152) == 1152


def _requests(n_steps=(150, 165, 180)):
    spec = h.bimanual_spec()
    its = h.chain(spec, list(range(0, 200, 15)))
    b = builder(spec, AnchoredSelector(), 5)
    out = []
    for step in n_steps:
        upto = [it for it in its if it.end_step <= step]
        out.append(b.build(upto, upto[-1].end_observation, []))
    return out


def test_a_request_hits_on_exactly_the_prefix_the_previous_one_sent():
    first, second, _ = _requests()
    estimate = PrefixCacheEstimate(minimum=1, step=1)  # no granularity: the raw shared prefix
    assert estimate.observe(first) == 0  # nothing was sent before
    shared = first.token_estimate()[1] - sum(message_tokens(m) for m in first.messages)
    for a, b in zip(first.messages, second.messages):
        if message_bytes(a) != message_bytes(b):
            break
        shared += message_tokens(b)
    cached = estimate.observe(second)
    assert cached == shared
    # The marked prefix of the new request is longer than what was really sent before it.
    assert 0 < cached < second.token_estimate()[1]


def test_an_earlier_request_still_counts_and_a_new_head_hits_nothing():
    first, second, third = _requests()
    estimate = PrefixCacheEstimate(minimum=1, step=1)
    estimate.observe(first)
    estimate.observe(second)
    assert estimate.observe(third) > 0
    other = PrefixCacheEstimate(minimum=1, step=1)
    other.observe(first)
    changed = dataclasses.replace(third, instructions=third.instructions + " changed")
    assert request_fingerprint(changed)[0] != request_fingerprint(third)[0]
    assert other.observe(changed) == 0
