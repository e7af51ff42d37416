"""IdentityMemo: one value per live object, by identity, gone with the object."""

from __future__ import annotations

import gc
from dataclasses import dataclass

from roboicl_core.memo import IdentityMemo


@dataclass(frozen=True)
class Snap:
    x: float


def test_the_same_object_gets_the_same_value_and_an_equal_one_its_own():
    memo: IdentityMemo[list[float]] = IdentityMemo()
    a, b = Snap(0.0), Snap(-0.0)  # equal as dataclasses, different as JSON
    first = memo.get(a, lambda: [a.x])
    assert memo.get(a, lambda: [99.0]) is first
    assert memo.get(b, lambda: [b.x]) is not first
    assert (memo.hits, memo.misses) == (1, 2)


def test_an_entry_goes_when_its_object_is_collected_and_a_reused_id_is_not_confused():
    memo: IdentityMemo[str] = IdentityMemo()
    a = Snap(1.0)
    memo.get(a, lambda: "a")
    assert len(memo) == 1
    del a
    gc.collect()
    assert len(memo) == 0
    for i in range(50):  # fresh objects often reuse a freed id: each must get its own value
        s = Snap(float(i))
        assert memo.get(s, lambda s=s: f"v{s.x}") == f"v{float(i)}"
        del s
