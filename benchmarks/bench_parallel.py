"""Two evaluation jobs on two cores (joblib launcher) vs the same two jobs sequentially.

    python benchmarks/bench_parallel.py [--layouts 2]

Prints both wall times and their ratio, measured in one run on this machine. Each job is franka lift
with ``--layouts`` episodes; a job's fixed cost (interpreter, imports, Hydra, the first robosuite build
with its EGL context, the reports) is paid once per worker, so the ratio grows with the episodes a job
runs (``--layouts 8`` is closer to an ablation's jobs).

It also prints the cores each mode kept busy (CPU seconds of the jobs over wall seconds): two jobs on
two cores can be at most ``2 / (cores one sequential job keeps busy)`` times faster, and a job that
already spreads work over threads (llvmpipe's rasteriser, the Franka's second render context when it
has two cores to itself) leaves less for a second job to gain.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time

from roboicl_core.cpus import machine_cpus


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run(sweep: str, layouts: int, *launcher: str) -> tuple[float, float]:
    """Wall seconds and CPU seconds of one multirun."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    t0, cpu0 = time.perf_counter(), _children_cpu()
    subprocess.run([sys.executable, "-m", "roboicl_core", "-m", *launcher, "memory=anchored,first_recent",
                    f"layouts={layouts}", "video=false", f"hydra.sweep.dir={sweep}"], check=True, env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0, _children_cpu() - cpu0


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", type=int, default=2, help="episodes per job")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["ROBOICL_DEMO_STORE"] = os.path.join(tmp, "demos")
        sequential, seq_cpu = run(os.path.join(tmp, "seq"), args.layouts)
        parallel, par_cpu = run(os.path.join(tmp, "par"), args.layouts, "hydra/launcher=joblib",
                                "hydra.launcher.n_jobs=2")
    print(f"2 jobs of {args.layouts} episodes each")
    print(f"2 jobs sequential (basic launcher): {sequential:.1f} s, {seq_cpu / sequential:.2f} cores busy")
    print(f"2 jobs on 2 cores (joblib n_jobs=2): {parallel:.1f} s, {par_cpu / parallel:.2f} cores busy")
    print(f"ceiling on {machine_cpus()} cores: {min(2.0, machine_cpus() * sequential / seq_cpu):.2f}x")
    print(f"speed-up sequential / parallel: {sequential / parallel:.2f}x (cores: {machine_cpus()})")


if __name__ == "__main__":
    main()
