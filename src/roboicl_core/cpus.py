"""How many CPU cores one episode's process may keep busy.

The framework runs one episode process on a machine, or several at once: ``concurrency`` worker
processes, the jobs of a joblib multirun, Ray actors (which reserve ``executor.num_cpus`` each). A
plugin that can spread its own work over threads (the Franka embodiment renders its two cameras on
two threads) asks :func:`cpus_per_episode` whether that would speed its episode up or only take a
core from another episode. The framework hands each process its share through the environment
(``ROBOICL_CPUS_PER_EPISODE``), which processes it starts inherit; without it, a process has every
core it may run on: :func:`machine_cpus`, the fewest of the affinity mask and the container's CPU
quota (cgroup v2 ``cpu.max``, cgroup v1 ``cpu.cfs_quota_us`` over ``cpu.cfs_period_us``), as
``joblib.cpu_count()`` counts them (joblib is no dependency of the main job, hence this reader).

A fractional quota rounds up (1.5 cores count as 2), as joblib, the JVM and Go's runtime round it: a
quota is a rate of CPU time, not a set of cores, so two threads under a 1.5-core quota still get the
whole 1.5 between them, where one thread would leave a third of it unused.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

ENV = "ROBOICL_CPUS_PER_EPISODE"
CGROUP_ROOT = Path("/sys/fs/cgroup")


def machine_cpus(cgroup_root: Path = CGROUP_ROOT) -> int:
    """The cores this process may keep busy: its affinity mask, bounded by its cgroup's CPU quota."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # macOS and Windows have no affinity call
        cores = os.cpu_count() or 1
    quota = cgroup_quota(cgroup_root)
    return max(1, min(cores, math.ceil(quota)) if quota is not None else cores)


def cgroup_quota(root: Path = CGROUP_ROOT) -> float | None:
    """The CPU quota of this process's cgroup in cores (the tighter of cgroup v2 and v1), None if unlimited.

    The files are read at the root of the mount, where a container sees its own cgroup (the cgroup
    namespace of Docker, Podman and Kubernetes puts it there). A missing, unreadable or malformed
    file counts as no limit: a wrong guess here costs speed, never a run."""
    quotas = [_ratio(root / "cpu.max"),  # v2: "max 100000" (no limit) or "<quota> <period>", in microseconds
              _ratio(root / "cpu" / "cpu.cfs_quota_us", root / "cpu" / "cpu.cfs_period_us")]  # v1: -1 is no limit
    limits = [q for q in quotas if q is not None]
    return min(limits) if limits else None


def _ratio(*files: Path) -> float | None:
    """A quota over its period, read from one file holding both or from one file each; None if no limit."""
    try:
        words = [word for file in files for word in file.read_text().split()][:2]
        quota, period = int(words[0]), int(words[1])
    except (OSError, ValueError, IndexError):  # no such file (the other cgroup version), "max", garbage
        return None
    return quota / period if quota > 0 and period > 0 else None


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


__all__ = ["CGROUP_ROOT", "ENV", "cgroup_quota", "cpus_per_episode", "declare_share", "machine_cpus", "share_among"]
