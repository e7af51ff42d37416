"""``executor=ray``: the episodes of one suite on a Ray cluster, ``concurrency`` of them in flight.

The driver (the process the command runs in) records TRAIN once per task, starts ``concurrency``
Ray actors and gives each the settings and the TRAIN bundles through Ray's object store. An actor
holds one ``evaluate.EpisodeRunner`` (its own embodiment, model, selector and gate) writing into a
private temporary directory; after each episode it sends back the results row and the episode's
files (``episodes/<key>/`` and the image blobs it wrote) as one tar archive. The driver alone
writes the run directory: it unpacks each episode into place (atomically: a resumed run never sees
half an episode), appends ``results.jsonl``, runs the end hooks and checks the run budget, exactly
as the local executor does (``parallel.schedule``). Workers therefore need neither the driver's
filesystem (demonstration store, run directory) nor its shell environment: the variables a worker
needs are sent with the job (``runtime_env``), the ones named in ``executor.env`` and the rendering
switches. Provider rate limits (``model.max_requests_per_minute`` ...) are one budget for the run,
kept by one small Ray actor. An actor that dies ends the suite as a dead local worker does
(``parallel.WorkerLost``: a resumable stop).

Each node needs RoboICL installed at the same version (the actors import it); a cluster whose nodes
do not can be given the code with Ray's own ``runtime_env`` (``py_modules``/``working_dir``).
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
import shutil
import tarfile
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .settings import RunSettings
from .types import TaskSpec

log = logging.getLogger("roboicl")

#: Variables every worker gets from the driver when they are set there (headless rendering, litellm's
#: offline price map), besides those named in ``executor.env``.
FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "LITELLM_LOCAL_MODEL_COST_MAP")


class WindowLimit:
    """The run's provider rate limits in one Ray actor (``ratelimit.window_take``'s rule)."""

    def __init__(self, requests: int | None, tokens: int | None, window_s: float = 60.0) -> None:
        self.requests, self.tokens, self.window_s = requests, tokens, float(window_s)
        self.sent: list[list[float]] = []

    def take(self, tokens: int, force: bool = False) -> float | None:
        """Record a request of ``tokens`` and return ``None`` when it fits (or ``force``); else the seconds to wait."""
        from .ratelimit import window_take

        return window_take(self.sent, time.time(), tokens, self.requests, self.tokens, self.window_s, force=force)


class RemoteRateLimit:
    """What an episode's ``rate_limit`` offers (``acquire``), backed by the run's ``WindowLimit`` actor."""

    def __init__(self, actor: Any, tokens_cap: int | None) -> None:
        self.actor, self.tokens_cap = actor, tokens_cap
        self.waited_s = 0.0

    def acquire(self, tokens: int = 0) -> float:
        import ray

        from .ratelimit import wait_for_room

        waited = wait_for_room(lambda t: ray.get(self.actor.take.remote(t)), tokens, self.tokens_cap, time.sleep,
                               max_wait_s=60.0, force=lambda t: ray.get(self.actor.take.remote(t, True)))
        self.waited_s += waited
        return waited


class EpisodeActor:
    """One worker: a runner writing into a private directory; returns each episode's row and files."""

    def __init__(self, settings: RunSettings, make_runner: Callable[[RunSettings], Any], trains: dict[str, Any],
                 secrets: Sequence[str], limit: Any = None) -> None:
        from .cpus import declare_share
        from .secrets import install_log_redaction, register_secrets

        declare_share(settings.executor_options.get("num_cpus", 1))  # what Ray reserved for this actor
        register_secrets(secrets)
        install_log_redaction()
        self.root = Path(tempfile.mkdtemp(prefix="roboicl-ray-"))
        self.settings = dataclasses.replace(settings, run_dir=str(self.root), concurrency=1, rate_limits={})
        self.runner = make_runner(self.settings)  # evaluate.EpisodeRunner
        self.runner.trains = dict(trains)  # the driver's TRAIN: this node never opens a store
        if limit is not None:
            self.runner.rate_limit = RemoteRateLimit(limit, settings.rate_limits.get("max_tokens_per_minute"))

    def run(self, task_name: str, layout: int) -> tuple[dict[str, Any], bytes]:
        task = next(t for t in self.settings.tasks if t.name == task_name)
        row = self.runner.run(task, layout)
        episode = self.root / "episodes" / row["key"]
        blobs = self.root / "blobs"
        buffer = io.BytesIO()
        with tarfile.open(fileobj=buffer, mode="w:gz", compresslevel=1) as tar:
            tar.add(episode, arcname=f"episodes/{row['key']}")
            if blobs.is_dir():
                tar.add(blobs, arcname="blobs")
        shutil.rmtree(episode)
        shutil.rmtree(blobs, ignore_errors=True)  # sent; the driver keeps them
        return row, buffer.getvalue()

    def close(self) -> None:
        self.runner.close()
        shutil.rmtree(self.root, ignore_errors=True)


def unpack_episode(run_dir: Path, row: dict[str, Any], archive: bytes) -> dict[str, Any]:
    """Put an actor's episode files into the run directory; returns the row.

    The archive is unpacked next to its place and renamed over it, so the episode directory is
    either the old one or the whole new one; image blobs are content-addressed and only added.
    """
    key = row["key"]
    staging = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=run_dir))
    try:
        with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
            tar.extractall(staging, filter="data")
        (run_dir / "blobs").mkdir(exist_ok=True)
        for blob in (staging / "blobs").glob("*") if (staging / "blobs").is_dir() else ():
            target = run_dir / "blobs" / blob.name
            if not target.exists():
                os.replace(blob, target)
        episodes = run_dir / "episodes"
        episodes.mkdir(exist_ok=True)
        if (episodes / key).exists():  # left by an interrupted earlier attempt
            shutil.rmtree(episodes / key)
        os.replace(staging / "episodes" / key, episodes / key)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return row


def _runtime_env(options: dict[str, Any]) -> dict[str, Any]:
    names = [*FORWARDED_ENV, *options.get("env", [])]
    missing = [n for n in options.get("env", []) if n not in os.environ]
    if missing:
        log.warning("roboicl: executor.env names %s, which this shell does not set; the workers will "
                    "not have it either", ", ".join(missing))
    return {"env_vars": {n: os.environ[n] for n in names if n in os.environ}}


def run_on_ray(settings: RunSettings, todo: Sequence[tuple[TaskSpec, int]], trains: dict[str, Any],
               finished: Callable[[TaskSpec, int, dict[str, Any], int], None],
               make_runner: Callable[[RunSettings], Any], bar: Any = None) -> None:
    """Run ``todo`` on the Ray cluster ``executor.address`` (see the module docstring).

    ``trains`` maps task names to their TRAIN bundles; ``make_runner(settings)`` builds an actor's
    runner (``evaluate.EpisodeRunner``); ``finished`` is called as ``parallel.schedule`` does.
    """
    import ray
    from ray.exceptions import RayActorError

    from .parallel import schedule
    from .secrets import secret_values

    options = settings.executor_options
    address = options.get("address", "auto")
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"runtime_env": _runtime_env(options), "log_to_driver": False,
                                  "configure_logging": False}
        if address is None:  # a private instance, sized for this run
            kwargs.update(num_cpus=max(1, int(settings.concurrency * options.get("num_cpus", 1))),
                          include_dashboard=False)
        try:
            ray.init(address=address, **kwargs)
        except ConnectionError as exc:
            raise ConnectionError(
                f"executor=ray found no Ray cluster at executor.address={address}: {exc}. Start one with "
                "`ray start --head` (then executor.address=auto), give its address, or use "
                "executor.address=null for a private instance."
            ) from None
    actors: list[Any] = []
    try:
        rates = settings.rate_limits
        limit = None
        if any(v is not None for v in rates.values()):
            limit = ray.remote(num_cpus=0)(WindowLimit).remote(rates.get("max_requests_per_minute"),
                                                               rates.get("max_tokens_per_minute"))
        trains_ref = ray.put(trains)
        remote_actor = ray.remote(EpisodeActor).options(num_cpus=options.get("num_cpus", 1))
        workers = min(settings.concurrency, len(todo))
        actors = [remote_actor.remote(settings, make_runner, trains_ref, tuple(secret_values()), limit) for _ in range(workers)]
        busy: dict[Any, Any] = {}

        def submit(task: TaskSpec, layout: int) -> Any:
            for future in [f for f in busy if f.done()]:
                del busy[future]
            actor = next(a for a in actors if all(a is not b for b in busy.values()))
            future = actor.run.remote(task.name, layout).future()
            busy[future] = actor
            return future

        run_dir = Path(settings.run_dir)
        schedule(todo, workers, submit, finished, receive=lambda result: unpack_episode(run_dir, *result), bar=bar,
                 lost=lambda exc: isinstance(exc, RayActorError),
                 describe_loss=lambda: "a Ray actor died (its process was killed, or its node was lost)",
                 run_dir=str(run_dir))
    finally:
        for actor in actors:
            try:
                ray.get(actor.close.remote(), timeout=60)
            except Exception:  # an actor that died took its directory with it
                pass
        if started:
            ray.shutdown()


__all__ = ["EpisodeActor", "FORWARDED_ENV", "RemoteRateLimit", "WindowLimit", "run_on_ray", "unpack_episode"]
