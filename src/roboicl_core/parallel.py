"""Episodes of one suite in flight at once (``concurrency`` > 1), each worker its own process.

A VLM answers in seconds, so a suite run one episode after another leaves the CPU idle. Here up
to ``concurrency`` episodes run at once in worker processes started with ``spawn`` (MuJoCo's EGL
contexts and robosuite are not thread-safe, and a fork would copy the driver's GL state). Each
worker holds its own runner (``evaluate.EpisodeRunner``: embodiment, model, selector, gate, TRAIN
bundles) and writes its episodes' files; the driver alone appends ``results.jsonl``,
in the order episodes finish, calls ``roboicl_episode_end`` and checks the run budget. Episodes
are independent, so their requests, receipts and scores are those of a ``concurrency=1`` run;
what depends on order is the scripted model's cached-token *estimate*, which counts the requests
one worker has sent, and wall times.

When the run budget is reached, episodes not yet started are cancelled and those in flight finish
and are recorded before the suite stops. A worker's error (a provider that stays down) stops the
suite the same way, then is raised in the driver.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from .settings import RunSettings
from .types import TaskSpec

#: This worker's settings and runner factory (set by ``_start_worker``), then its runner.
_WORKER: dict[str, Any] = {}


def _start_worker(settings: RunSettings, secrets: Sequence[str], make_runner: Callable[[RunSettings], Any],
                  cpus: str = "") -> None:
    """Worker set-up: the driver's secrets are redacted here too, the worker's share of the cores
    is declared (``cpus``); the runner is built lazily."""
    from .artifacts import install_log_redaction, register_secrets
    from .cpus import declare_share

    if cpus:
        declare_share(cpus)
    register_secrets(secrets)
    install_log_redaction()
    _WORKER.update(settings=settings, make_runner=make_runner, runner=None)


def _run_one(task_name: str, layout: int) -> dict[str, Any]:
    if _WORKER["runner"] is None:
        _WORKER["runner"] = _WORKER["make_runner"](_WORKER["settings"])
    task = next(t for t in _WORKER["settings"].tasks if t.name == task_name)
    row: dict[str, Any] = _WORKER["runner"].run(task, layout)
    return row


def run_in_workers(settings: RunSettings, todo: Sequence[tuple[TaskSpec, int]],
                   finished: Callable[[TaskSpec, int, dict[str, Any], int], None],
                   make_runner: Callable[[RunSettings], Any], bar: Any = None) -> None:
    """Run ``todo`` in ``settings.concurrency`` workers; ``finished(task, layout, row, left)`` per episode.

    Each worker builds one runner with ``make_runner(settings)`` (picklable: a class such as
    ``evaluate.EpisodeRunner``) and calls its ``run(task, layout)`` for every episode it is given.
    ``finished`` may raise (the run budget): nothing more starts, episodes in flight are still
    recorded, then the first error is raised.
    """
    from .artifacts import secret_values
    from .cpus import share_among

    workers = min(settings.concurrency, len(todo))
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker,
                               initargs=(settings, tuple(secret_values()), make_runner, share_among(workers)))
    try:
        schedule(todo, workers, lambda task, layout: pool.submit(_run_one, task.name, layout), finished, bar=bar)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def schedule(todo: Sequence[tuple[TaskSpec, int]], workers: int,
             submit: Callable[[TaskSpec, int], Future[Any]],
             finished: Callable[[TaskSpec, int, dict[str, Any], int], None],
             receive: Callable[[Any], dict[str, Any]] | None = None, bar: Any = None) -> None:
    """Keep up to ``workers`` episodes in flight; hand each finished one to ``finished`` in this thread.

    ``submit(task, layout)`` starts an episode and returns its future (a process pool's, or a Ray
    object reference's ``future()``); ``receive(result)`` turns what it returns into the results
    row (the Ray executor unpacks the episode's files there). A failed episode, or ``finished``
    raising (the run budget), starts nothing more; episodes in flight are still recorded, then the
    first error is raised.
    """
    queue = list(todo)
    running: dict[Future[Any], tuple[TaskSpec, int]] = {}
    error: BaseException | None = None
    left = len(todo)
    while queue or running:
        while queue and error is None and len(running) < workers:
            task, layout = queue.pop(0)
            running[submit(task, layout)] = (task, layout)
        if bar is not None:
            bar.set_description(f"episodes ({len(running)} in flight)")
        if not running:
            break
        done, _ = wait(running, return_when=FIRST_COMPLETED)
        for future in done:
            task, layout = running.pop(future)
            left -= 1
            try:
                result = future.result()
                row = receive(result) if receive is not None else result
            except BaseException as exc:  # a worker's failure stops the suite like a sequential one
                error = error or exc
                continue
            try:
                finished(task, layout, row, left if error is None else 0)
            except BaseException as exc:
                error = error or exc
        if error is not None:
            queue.clear()
    if error is not None:
        raise error


__all__ = ["run_in_workers", "schedule"]
