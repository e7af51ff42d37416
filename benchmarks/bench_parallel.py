"""Two evaluation jobs on two cores (joblib launcher) vs the same two jobs sequentially.

    python benchmarks/bench_parallel.py

Prints both wall times and their ratio, measured in one run on this machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time


def run(sweep: str, *launcher: str) -> float:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "roboicl_core", "-m", *launcher, "memory=anchored,first_recent",
                    "layouts=2", "video=false", f"hydra.sweep.dir={sweep}"], check=True, env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["ROBOICL_DEMO_STORE"] = os.path.join(tmp, "demos")
        sequential = run(os.path.join(tmp, "seq"))
        parallel = run(os.path.join(tmp, "par"), "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    print(f"2 jobs sequential (basic launcher): {sequential:.1f} s")
    print(f"2 jobs on 2 cores (joblib n_jobs=2): {parallel:.1f} s")
    print(f"speed-up sequential / parallel: {sequential / parallel:.2f}x (cores: {os.cpu_count()})")


if __name__ == "__main__":
    main()
