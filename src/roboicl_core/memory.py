"""LIVE interaction memory: which committed interactions a request shows in full.

A selector is a pure function of the committed interactions, the current step, the step limit T
and the slot count B. It returns the indices shown in full and the subset that stays fixed for
the rest of the episode (the request builder may cache-mark those). Everything not shown is
folded by the builder into merged ``<TRAJECTORY_GAP>`` records (the reference harness's gap format).

Built-ins:

* ``anchored`` (the paper): B−1 fixed anchors at ``⌊iT/B⌋`` plus the latest interaction;
* ``anchored_append``: the same anchors plus an append-only tail that compacts every ``tail``
  interactions, so each request extends the previous one (prompt-cache friendly);
* ``first_recent`` (the paper's ablation): the first interaction plus the latest B−1;
* ``full``: every interaction (unbounded; the image cap decides whether it fits);
* ``none``: no interaction in full; the request shows gaps and the current observation only.

Every built-in takes ``gap_chunks``: how many omitted chunks each gap lists one by one with its
execution note. ``None`` (the default) lists every one, the reference format, so no note the model
wrote is lost; a number keeps the gap text flat in T (totals plus the latest ``gap_chunks``
chunks), and the instructions then say which notes are left out (``gap_listing``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from .contracts import ImageBudgeted, MemorySelection, MemorySelector
from .types import Interaction


class GapListing:
    """The ``gap_chunks`` option every built-in selector takes (see the module docstring)."""

    def __init__(self, gap_chunks: int | None = None) -> None:
        """Options:
            gap_chunks: how many omitted chunks each <TRAJECTORY_GAP> lists one by one with its execution
                note; null (the reference format): every one, so no note is lost (the gap text grows by
                about 300 characters per omitted chunk); N keeps it flat in T: totals over all omitted
                chunks plus the latest N with their notes
        """
        if gap_chunks is not None and (isinstance(gap_chunks, bool) or not isinstance(gap_chunks, int)
                                       or gap_chunks < 0):
            raise ValueError(f"memory.gap_chunks={gap_chunks!r} is not valid; use a whole number >= 0 (the latest "
                             "omitted chunks each gap lists with their notes) or null (every one)")
        self.gap_chunks = gap_chunks


def gap_listing(selector: MemorySelector) -> int | None:
    """How many omitted chunks each of ``selector``'s gaps lists one by one (``None``: every one).

    A selector that does not say (a third-party one without ``gap_chunks``) gets the full listing.
    """
    listed = getattr(selector, "gap_chunks", None)
    return None if listed is None else int(listed)


def anchor_schedule(max_steps: int, slots: int) -> tuple[int, ...]:
    """The B−1 fixed anchor targets ``⌊iT/B⌋, i = 0..B−2``, deduplicated and sorted.

    T=700, B=5 gives (0, 140, 280, 420); T=1050, B=12 gives (0, 87, 175, ..., 875).
    """
    if slots < 1:
        raise ValueError(f"memory slots B={slots} is not valid; anchored memory needs B >= 1.")
    if max_steps < 1:
        raise ValueError(f"step limit T={max_steps} is not valid; it must be >= 1.")
    return tuple(sorted({i * max_steps // slots for i in range(slots - 1)}))


def check_committed(interactions: Sequence[Interaction]) -> None:
    """Committed interactions are positive-length and chronological (the episode loop's promise)."""
    prev_end = 0
    for j, it in enumerate(interactions):
        assert it.end_step > it.start_step, (
            f"interaction {j} spans [{it.start_step}, {it.end_step}]: only positive-length executed "
            f"transitions may be committed; zero-step exchanges stay in the request tail"
        )
        assert it.start_step >= prev_end, (
            f"interaction {j} starts at {it.start_step}, before the previous one ended at {prev_end}"
        )
        prev_end = it.end_step


def _latest(interactions: Sequence[Interaction], current_step: int) -> int | None:
    for j in range(len(interactions) - 1, -1, -1):
        if interactions[j].end_step <= current_step:
            return j
    return None


def _anchor_holders(interactions: Sequence[Interaction], max_steps: int, slots: int) -> set[int]:
    """Indices of the chunks holding the anchors (the first chunk that holds each)."""
    held: set[int] = set()
    for a in anchor_schedule(max_steps, slots):
        for j, it in enumerate(interactions):
            if (it.start_step < a <= it.end_step) or (a == 0 and it.start_step == 0):
                held.add(j)
                break
    return held


class AnchoredSelector(GapListing):
    """B−1 fixed temporal anchors plus the latest interaction (deduplicated).

    A chunk ``[s, e]`` holds anchor ``a`` when ``s < a <= e``; anchor 0 is held by the first
    chunk that starts at 0. Each anchor is held by the first chunk that satisfies this, so an
    anchor chunk never changes once committed and is reported as ``stable``. When T/B < H one
    chunk may hold several anchors, so fewer than B chunks can be shown.
    """

    name = "anchored"

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        check_committed(interactions)
        held = _anchor_holders(interactions, max_steps, slots)
        shown = set(held)
        latest = _latest(interactions, current_step)
        if latest is not None:
            shown.add(latest)
        return MemorySelection(shown=tuple(sorted(shown)), stable=tuple(sorted(held)))

    def max_shown(self, slots: int) -> int | None:
        return slots

    def max_images(self, slots: int) -> int:
        """Worst-case LIVE observation images: 2 per shown chunk; the current one is the latest's end."""
        return 2 * slots

    def with_image_budget(self, images: int) -> AnchoredSelector:
        return self  # a fixed layout: the room changes nothing


def shown_images(interactions: Sequence[Interaction], shown: Sequence[int], current_step: int) -> int:
    """LIVE observation images of a selection, as the request builder lays it out.

    Each shown interaction shows its start and end observation; an observation equal to the one
    just shown (adjacent chunks) is not repeated, and the current observation closes the request.
    """
    images, last = 0, None
    for j in sorted(shown):
        it = interactions[j]
        for step in (it.start_step, it.end_step):
            if step != last:
                images, last = images + 1, step
    return images + (current_step != last)


class AnchoredAppendSelector(GapListing):
    """The paper's B−1 anchors plus an append-only tail, so consecutive requests share their prefix.

    ``anchored`` shows the latest interaction and folds the previous latest into a gap, so every
    request differs from the one before it right after the last anchor and a provider's prompt
    cache stops there. Here the interactions after the last compaction stay in full, in order: the
    next request is the previous one plus the new interaction, a byte prefix a provider reuses.
    The tail compacts (the interactions before the newest are folded into a gap, as ``anchored``
    would) when it would exceed ``tail`` interactions (default B) or, once the request builder has
    told it the LIVE images a request has room for (``with_image_budget``), when showing it would
    exceed them. Anchors are held exactly as in ``anchored`` and are the only ``stable``
    (cache-marked) interactions, so at the compacted layout it needs no more images than
    ``anchored``. The tail start is recomputed from the interactions alone (a pure function).
    """

    name = "anchored_append"

    def __init__(self, tail: int | None = None, gap_chunks: int | None = None) -> None:
        """Options:
            tail: interactions per tail before it compacts; null: B (memory_slots)
            gap_chunks: omitted chunks each gap lists with their notes (the latest); null: every one
        """
        super().__init__(gap_chunks)
        if tail is not None and (isinstance(tail, bool) or not isinstance(tail, int) or tail < 1):
            raise ValueError(f"memory.tail={tail!r} is not valid; use a whole number >= 1 or null (= B)")
        self.tail = tail
        self.images: int | None = None  # LIVE images a request has room for, once told (with_image_budget)

    def with_image_budget(self, images: int) -> AnchoredAppendSelector:
        budgeted = AnchoredAppendSelector(self.tail, self.gap_chunks)
        budgeted.images = int(images)
        return budgeted

    def _length(self, slots: int) -> int:
        return max(1, int(self.tail if self.tail is not None else slots))

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        anchored = AnchoredSelector().select(interactions, current_step, max_steps, slots)
        latest = _latest(interactions, current_step)
        if latest is None:
            return anchored
        length = self._length(slots)
        holders = sorted(_anchor_holders(interactions, max_steps, slots))
        start = 0
        for j in range(1, latest + 1):  # replay the compactions: where the tail at j would start
            if j - start + 1 > length:
                start = j
            elif self.images is not None:  # the request right after j committed, had it kept the tail
                shown = {h for h in holders if h <= j} | set(range(start, j + 1))
                if shown_images(interactions, tuple(shown), interactions[j].end_step) > self.images:
                    start = j
        shown = set(anchored.shown) | set(range(start, latest + 1))
        return MemorySelection(shown=tuple(sorted(shown)), stable=anchored.stable)

    def max_shown(self, slots: int) -> int | None:
        return max(0, slots - 1) + self._length(slots)

    def max_images(self, slots: int) -> int:
        """Anchors two images each; the contiguous tail its chunks plus one (shared endpoints).

        With an image budget the tail compacts before exceeding it, down to ``anchored``'s layout.
        """
        unbudgeted = 2 * max(0, slots - 1) + self._length(slots) + 1
        if self.images is None:
            return unbudgeted
        return min(unbudgeted, max(2 * slots, self.images))


class FirstRecentSelector(GapListing):
    """The first interaction plus the latest B−1 (the paper's recent-memory ablation)."""

    name = "first_recent"

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        check_committed(interactions)
        if slots < 1:
            raise ValueError(f"memory slots B={slots} is not valid; first_recent needs B >= 1.")
        latest = _latest(interactions, current_step)
        if latest is None:
            return MemorySelection(shown=(), stable=())
        recent = range(max(0, latest - (slots - 1) + 1), latest + 1) if slots > 1 else range(0)
        shown = sorted({0, *recent})
        return MemorySelection(shown=tuple(shown), stable=(0,))

    def max_shown(self, slots: int) -> int | None:
        return slots

    def max_images(self, slots: int) -> int:
        # With B=1 only the first chunk is shown, so the current observation is one more image.
        return 2 * slots if slots > 1 else 3

    def with_image_budget(self, images: int) -> FirstRecentSelector:
        return self  # a fixed layout: the room changes nothing


class FullSelector(GapListing):
    """Every committed interaction, all of them stable."""

    name = "full"

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        check_committed(interactions)
        everything = tuple(range(len(interactions)))
        return MemorySelection(shown=everything, stable=everything)

    def max_shown(self, slots: int) -> int | None:
        return None


class NoMemorySelector(GapListing):
    """No interaction in full: omitted history is one gap (with its notes), then the current view."""

    name = "none"

    def select(
        self, interactions: Sequence[Interaction], current_step: int, max_steps: int, slots: int
    ) -> MemorySelection:
        check_committed(interactions)
        return MemorySelection(shown=(), stable=())

    def max_shown(self, slots: int) -> int | None:
        return 0

    def max_images(self, slots: int) -> int:
        return 1

    def with_image_budget(self, images: int) -> NoMemorySelector:
        return self  # a fixed layout: the room changes nothing


#: The built-in selectors by name; each class is its own factory (its constructor's parameters are its options).
SELECTORS: dict[str, Callable[..., MemorySelector]] = {
    cls.name: cls
    for cls in (AnchoredSelector, AnchoredAppendSelector, FirstRecentSelector, FullSelector, NoMemorySelector)
}


def fit_to_images(selector: MemorySelector, live_images: int) -> MemorySelector:
    """``selector`` told a request has room for ``live_images`` LIVE images (``ImageBudgeted``), when it can be."""
    return selector.with_image_budget(live_images) if isinstance(selector, ImageBudgeted) else selector


def live_image_bound(selector: MemorySelector, slots: int, nominal_chunks: int) -> int:
    """Worst-case LIVE observation images a (fitted) selector can put in one request.

    An ``ImageBudgeted`` selector says it (``max_images(slots)``); otherwise two images per shown chunk
    plus the current observation. An unbounded selector (``max_shown`` is ``None``) shows every chunk, so
    adjacent chunks share endpoints: it is estimated as ``nominal_chunks + 1`` (T/H full-length
    chunks). The request builder still counts every request exactly and refuses one over the cap.
    """
    if isinstance(selector, ImageBudgeted):
        return int(selector.max_images(slots))
    shown = selector.max_shown(slots)
    if shown is None:
        return nominal_chunks + 1
    return 2 * shown + 1


__all__ = [
    "SELECTORS",
    "AnchoredAppendSelector",
    "AnchoredSelector",
    "FirstRecentSelector",
    "FullSelector",
    "GapListing",
    "NoMemorySelector",
    "anchor_schedule",
    "check_committed",
    "fit_to_images",
    "gap_listing",
    "live_image_bound",
    "shown_images",
]
