"""Speed of the bimanual embodiment: simulation without rendering, and triptych render + JPEG.

Prints
* simulated seconds per wall second for bare control steps (``apply`` only) and for the scripted
  expert driven through the core executor (validation, IK, guards, expert planning), per task;
* milliseconds per triptych (three 640x480 renders, mosaic, JPEG encode).

Targets (issue #5): >= 20x real time without rendering, <= 40 ms per triptych.

    MUJOCO_GL=egl python benchmarks/bench_bimanual.py [--steps 250] [--renders 30]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from roboicl_bimanual.embodiment import CONTROL_HZ, BimanualEmbodiment  # noqa: E402
from roboicl_bimanual.rollout import run_expert  # noqa: E402
from roboicl_bimanual.tasks import TASKS  # noqa: E402
from roboicl_core.images import encode_jpeg, mosaic  # noqa: E402


def bare_steps(emb: BimanualEmbodiment, task, steps: int) -> float:
    """Simulated seconds per wall second of ``apply`` holding the current joints."""
    emb.reset(task, 0, 0)
    hold = emb.joint_state()
    grippers = {"left": 1.0, "right": 1.0}
    t0 = time.perf_counter()
    for _ in range(steps):
        emb.apply(hold, grippers)
    return steps / CONTROL_HZ / (time.perf_counter() - t0)


def expert_episode(emb: BimanualEmbodiment, task) -> tuple[float, int, float]:
    """Simulated seconds per wall second of the expert's control loop (reset excluded)."""
    r = run_expert(emb, task, 0, horizon=10)
    return r.steps / CONTROL_HZ / r.wall_s, r.steps, r.progress.score


def triptych_ms(emb: BimanualEmbodiment, renders: int) -> tuple[float, float, int]:
    """(render ms, render + mosaic + JPEG ms, JPEG bytes) per triptych, after one warm-up."""
    emb.reset(TASKS[0], 0, 0)
    emb.observe(render=True)
    render_s = total_s = 0.0
    size = 0
    for _ in range(renders):
        t0 = time.perf_counter()
        obs = emb.observe(render=True)
        t1 = time.perf_counter()
        jpeg = encode_jpeg(mosaic(obs.images, emb.spec))
        t2 = time.perf_counter()
        render_s += t1 - t0
        total_s += t2 - t0
        size = len(jpeg)
        emb.apply(emb.joint_state(), {"left": 1.0, "right": 1.0})
    return 1e3 * render_s / renders, 1e3 * total_s / renders, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=250, help="bare control steps per task")
    ap.add_argument("--renders", type=int, default=30, help="triptychs to time")
    args = ap.parse_args()

    emb = BimanualEmbodiment()
    try:
        print(f"{'task':<20} {'bare x realtime':>16} {'expert x realtime':>18} {'steps':>6} {'score':>6}")
        bare_all, expert_all = [], []
        for task in TASKS:
            bare = bare_steps(emb, task, args.steps)
            rate, steps, score = expert_episode(emb, task)
            bare_all.append(bare)
            expert_all.append(rate)
            print(f"{task.name:<20} {bare:>16.1f} {rate:>18.1f} {steps:>6d} {score:>6.0f}")
        print(f"{'min / median':<20} {min(bare_all):>7.1f} / {np.median(bare_all):<6.1f} "
              f"{min(expert_all):>9.1f} / {np.median(expert_all):<6.1f}   (target >= 20x)")
        render, total, size = triptych_ms(emb, args.renders)
        print(f"triptych: {render:.1f} ms render (3 x 640x480), {total:.1f} ms with mosaic + JPEG "
              f"({size / 1024:.0f} KiB)   (target <= 40 ms)")
    finally:
        emb.close()


if __name__ == "__main__":
    main()
