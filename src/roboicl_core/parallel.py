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

A worker never outlives its driver: the kernel kills it when the driver dies (Linux's
parent-death signal), and it checks that its driver is still its parent before every file it
writes (``orphan_check``, called by the episode recorder, hence between control steps too), so a
resume never finds an episode directory that a stray worker of the killed run is still writing.
A worker that dies (killed, out of memory) is not retried: whatever killed it would likely kill
it again. The suite stops as at the run budget: episodes other workers finish are recorded, the
reports are rewritten, and ``WorkerLost`` says which episode was lost and that rerunning the same
command resumes (exit status 3, incomplete and resumable; the lost episodes run again from their
start).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .settings import RunSettings
from .types import TaskSpec

#: This worker's settings and runner factory (set by ``_start_worker``), then its runner.
_WORKER: dict[str, Any] = {}


#: Exit status of a worker that found its driver gone.
ORPHAN_EXIT = 70


class WorkerLost(RuntimeError):
    """A worker process or Ray actor died mid-episode; the run is incomplete and resumes when rerun."""

    def __init__(self, what: str, episodes: Sequence[str], run_dir: str) -> None:
        self.episodes, self.run_dir = list(episodes), run_dir
        lost = ", ".join(episodes) or "none"
        super().__init__(
            f"{what}; lost in flight: {lost}. The suite stopped: the episodes that finished are "
            f"recorded and the reports rewritten. Rerun the same command to resume: the lost episodes run "
            f"again from their start (run directory: {run_dir}).")


def _die_with(driver: int) -> None:
    """Ask the kernel to kill this process when its parent dies (Linux); elsewhere the checks below do."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != driver:  # the driver died before the signal was armed
        os._exit(ORPHAN_EXIT)

    def watch() -> None:  # a worker blocked in a provider call writes nothing, but must still go
        while True:
            threading.Event().wait(1.0)
            if os.getppid() != driver:
                os._exit(ORPHAN_EXIT)

    threading.Thread(target=watch, name="roboicl-orphan-watch", daemon=True).start()


def orphan_check() -> None:
    """In a worker whose driver is gone, end the process before it writes another file."""
    driver = _WORKER.get("driver")
    if driver is not None and os.getppid() != driver:
        os._exit(ORPHAN_EXIT)


def _start_worker(settings: RunSettings, secrets: Sequence[str], make_runner: Callable[[RunSettings], Any],
                  cpus: str = "", driver: int | None = None) -> None:
    """Worker set-up: tied to the driver's life (``driver``: its PID), the driver's secrets are
    redacted here too, the worker's share of the cores is declared (``cpus``); the runner is built lazily."""
    from .cpus import declare_share
    from .secrets import install_log_redaction, register_secrets

    if driver is not None:
        _die_with(driver)
    if cpus:
        declare_share(cpus)
    register_secrets(secrets)
    install_log_redaction()
    _WORKER.update(settings=settings, make_runner=make_runner, runner=None, driver=driver)


def _run_one(task_name: str, layout: int) -> dict[str, Any]:
    if _WORKER["runner"] is None:
        runner = _WORKER["make_runner"](_WORKER["settings"])
        runner.write_check = orphan_check
        _WORKER["runner"] = runner
    task = next(t for t in _WORKER["settings"].tasks if t.name == task_name)
    row: dict[str, Any] = _WORKER["runner"].run(task, layout)
    return row


def _exit_described(processes: Sequence[Any]) -> str:
    """What ended a dead worker among ``processes`` (the pool's ``multiprocessing.Process`` objects)."""
    for process in processes:  # the pool fails the futures before it has reaped its workers
        process.join(timeout=1.0)
    codes = [p.exitcode for p in processes if p.exitcode]
    for code in codes:
        if code < 0:
            try:
                return f"a worker process was killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"a worker process was killed by signal {-code}"
    if codes:
        return f"a worker process exited with status {codes[0]}"
    return "a worker process died (killed, or out of memory)"


def run_in_workers(settings: RunSettings, todo: Sequence[tuple[TaskSpec, int]],
                   finished: Callable[[TaskSpec, int, dict[str, Any], int], None],
                   make_runner: Callable[[RunSettings], Any], bar: Any = None) -> None:
    """Run ``todo`` in ``settings.concurrency`` workers; ``finished(task, layout, row, left)`` per episode.

    Each worker builds one runner with ``make_runner(settings)`` (picklable: a class such as
    ``evaluate.EpisodeRunner``) and calls its ``run(task, layout)`` for every episode it is given.
    ``finished`` may raise (the run budget): nothing more starts, episodes in flight are still
    recorded, then the first error is raised.
    """
    from .cpus import share_among
    from .secrets import secret_values

    workers = min(settings.concurrency, len(todo))
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_start_worker,
                               initargs=(settings, tuple(secret_values()), make_runner, share_among(workers),
                                         os.getpid()))
    processes: dict[int, Any] = {}  # kept past the pool's own bookkeeping, to say how a dead one ended

    def submit(task: TaskSpec, layout: int) -> Future[Any]:
        future = pool.submit(_run_one, task.name, layout)
        processes.update(getattr(pool, "_processes", None) or {})
        return future

    try:
        schedule(todo, workers, submit, finished, bar=bar, lost=lambda exc: isinstance(exc, BrokenProcessPool),
                 describe_loss=lambda: _exit_described(list(processes.values())), run_dir=str(settings.run_dir))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def schedule(todo: Sequence[tuple[TaskSpec, int]], workers: int,
             submit: Callable[[TaskSpec, int], Future[Any]],
             finished: Callable[[TaskSpec, int, dict[str, Any], int], None],
             receive: Callable[[Any], dict[str, Any]] | None = None, bar: Any = None,
             lost: Callable[[BaseException], bool] = lambda exc: False,
             describe_loss: Callable[[], str] = lambda: "a worker died", run_dir: str = "") -> None:
    """Keep up to ``workers`` episodes in flight; hand each finished one to ``finished`` in this thread.

    ``submit(task, layout)`` starts an episode and returns its future (a process pool's, or a Ray
    object reference's ``future()``); ``receive(result)`` turns what it returns into the results
    row (the Ray executor unpacks the episode's files there). A failed episode, or ``finished``
    raising (the run budget), starts nothing more; episodes in flight are still recorded, then the
    first error is raised. An episode whose worker died (``lost(error)``) becomes ``WorkerLost``,
    naming every episode lost so (``describe_loss()`` says how the worker ended).
    """
    queue = list(todo)
    running: dict[Future[Any], tuple[TaskSpec, int]] = {}
    error: BaseException | None = None
    gone: list[str] = []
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
                if lost(exc):
                    gone.append(f"{task.name} layout {layout}")
                    exc = WorkerLost(describe_loss(), gone, run_dir)
                    if error is None or isinstance(error, WorkerLost):
                        error = exc  # naming every episode lost so far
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


__all__ = ["ORPHAN_EXIT", "WorkerLost", "orphan_check", "run_in_workers", "schedule"]
