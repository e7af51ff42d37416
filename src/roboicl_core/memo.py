"""Values computed once per live object, keyed by identity.

Observations, exchanges and messages are frozen snapshots, so whatever is derived from one (its
JPEG, its request messages, its canonical bytes) can be kept for as long as the object lives and
reused whenever the same object comes back. Equality would be the wrong key: comparing two
observations means comparing megabytes of pixels, and frozen dataclasses compare ``0.0 == -0.0``
although their JSON differs. An entry is dropped when its object is garbage-collected, so a memo
never outlives what it describes and never holds it alive.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import Any, Generic, TypeVar

V = TypeVar("V")


class IdentityMemo(Generic[V]):
    """``get(obj, make)``: ``make()`` the first time ``obj`` is seen, the same value after that."""

    def __init__(self) -> None:
        self._items: dict[int, tuple[weakref.ref[Any], V]] = {}
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._items)

    def get(self, obj: object, make: Callable[[], V]) -> V:
        oid = id(obj)
        found = self._items.get(oid)
        if found is not None and found[0]() is obj:
            self.hits += 1
            return found[1]
        self.misses += 1
        value = make()
        self._items[oid] = (weakref.ref(obj, lambda ref: self._forget(oid, ref)), value)
        return value

    def _forget(self, oid: int, ref: weakref.ref[Any]) -> None:
        found = self._items.get(oid)
        if found is not None and found[0] is ref:
            del self._items[oid]


__all__ = ["IdentityMemo"]
