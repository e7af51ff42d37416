"""One provider budget for every process of a run: ``model.max_requests_per_minute`` / ``_tokens_``."""

from __future__ import annotations

import multiprocessing
import time

import pytest

from roboicl_core.ratelimit import SharedRateLimit


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def test_requests_beyond_the_per_minute_limit_wait_for_the_window(tmp_path):
    clock = FakeClock()
    limit = SharedRateLimit(tmp_path / "rl.json", requests=3, clock=clock, sleep=clock.sleep)
    assert [limit.acquire() for _ in range(3)] == [0.0, 0.0, 0.0]
    waited = limit.acquire()  # the fourth in the same minute waits until the first leaves
    assert waited == pytest.approx(60.0) and clock.now == pytest.approx(1060.0)


def test_tokens_per_minute_count_each_requests_input(tmp_path):
    clock = FakeClock()
    limit = SharedRateLimit(tmp_path / "rl.json", tokens=10_000, clock=clock, sleep=clock.sleep)
    assert limit.acquire(6_000) == 0.0
    clock.now += 30
    assert limit.acquire(6_000) == pytest.approx(30.0)  # waits for the first 6,000 to leave the window
    assert limit.acquire(50_000) > 0  # a request above the whole budget still goes, alone in its window
    with pytest.raises(ValueError, match="max_requests_per_minute"):
        SharedRateLimit(tmp_path / "x.json", requests=0)


def _burst(path: str, n: int, out) -> None:
    limit = SharedRateLimit(path, requests=4, window_s=1.0)
    for _ in range(n):
        limit.acquire()
        out.put(time.time())


def test_processes_of_one_run_share_one_budget(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_burst, args=(str(tmp_path / "rl.json"), 4, out)) for _ in range(2)]
    for p in procs:
        p.start()
    stamps = sorted(out.get(timeout=60) for _ in range(8))
    for p in procs:
        p.join(30)
    # 8 requests at 4 per second across two processes: the last four a full window after the first four.
    assert stamps[4] - stamps[0] >= 0.95
    assert all(stamps[i + 4] - stamps[i] >= 0.95 for i in range(4))
