"""How many CPU cores one episode's process may keep busy.

The framework runs one episode process on a machine, or several at once: ``concurrency`` worker
processes, the jobs of a joblib multirun, Ray actors (which reserve ``executor.num_cpus`` each). A
plugin that can spread its own work over threads (the Franka embodiment renders its two cameras on
two threads) asks :func:`cpus_per_episode` whether that would speed its episode up or only take a
core from another episode. The framework hands each process its share through the environment
(``ROBOICL_CPUS_PER_EPISODE``), which processes it starts inherit; without it, a process has every
core it may run on.
"""

from __future__ import annotations

import os

ENV = "ROBOICL_CPUS_PER_EPISODE"


def machine_cpus() -> int:
    """The cores this process may run on (its affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS and Windows have no affinity call
        return os.cpu_count() or 1


def cpus_per_episode() -> float:
    """The cores this process's episode may keep busy: its share when the framework set one."""
    raw = os.environ.get(ENV, "")
    try:
        share = float(raw)
    except ValueError:
        share = 0.0
    return share if share > 0 else float(machine_cpus())


def share_among(processes: int) -> str:
    """The share (as ``ENV`` holds it) of each of ``processes`` episode processes started from here."""
    return repr(cpus_per_episode() / max(1, int(processes)))


def declare_share(share: float | str) -> None:
    """Set this process's share (a worker's set-up; the processes it starts inherit it)."""
    os.environ[ENV] = repr(float(share))


__all__ = ["ENV", "cpus_per_episode", "declare_share", "machine_cpus", "share_among"]
