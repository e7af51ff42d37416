"""robosuite 1.5.2 Panda embodiment: build, reset, control-step and render costs.

Per task: environment build (first in the process includes importing robosuite), soft reset
(``hard_reset=False`` + settling, without and with the two step-0 renders), control steps per second
without rendering (``apply`` alone, and a full executor step: accumulate -> IK -> guards -> apply ->
observe), and milliseconds per two-view render plus the 1280x480 mosaic JPEG at quality 90.

The two views render in parallel (two GL contexts, llvmpipe's rasteriser threads shared), so the
'2-view render' wall time needs both cores free: other processes on the machine show up in it
directly. 'render CPU' is the process CPU time of the same renders, all threads together: the work
itself, which neighbours change much less. Medians over ``--renders``.

    MUJOCO_GL=egl python benchmarks/bench_franka.py [--tasks lift,door] [--steps 200] [--renders 20]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from roboicl_core.execution import Executor  # noqa: E402
from roboicl_core.images import encode_jpeg, mosaic  # noqa: E402
from roboicl_core.types import ActionChunk  # noqa: E402
from roboicl_franka.tasks import TASKS  # noqa: E402


def ms(seconds: float) -> str:
    return f"{seconds * 1000:7.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--renders", type=int, default=20)
    args = ap.parse_args()

    t0 = time.perf_counter()
    from roboicl_franka.embodiment import FrankaEmbodiment

    emb = FrankaEmbodiment()
    print(f"import embodiment module: {ms(time.perf_counter() - t0)}")
    print(f"{'task':<20} {'build':>10} {'reset':>10} {'reset+2 renders':>16} {'apply/s':>9} "
          f"{'exec step/s':>12} {'2-view render':>14} {'render CPU':>11} {'+JPEG q90':>10} {'JPEG KB':>8}")
    for name in args.tasks.split(","):
        task = TASKS[name].spec
        t = time.perf_counter()
        emb.reset(task, 0, 0)  # builds the scene (and imports robosuite the first time)
        build = time.perf_counter() - t

        resets = []
        for layout in range(1, 6):
            t = time.perf_counter()
            emb._soft_reset(layout, 0)
            resets.append(time.perf_counter() - t)
        t = time.perf_counter()
        for layout in range(1, 6):
            emb.reset(task, layout, 0)
        reset_render = (time.perf_counter() - t) / 5

        q = emb.joint_state()["arm"]
        t = time.perf_counter()
        for _ in range(args.steps):
            emb.apply({"arm": q}, {"arm": 1.0})
        apply_rate = args.steps / (time.perf_counter() - t)

        obs = emb.reset(task, 0, 0)
        executor = Executor(emb, emb.spec, 5)
        rows = np.zeros((5, 7))
        rows[:, 0] = 0.002 * np.array([1, 1, -1, -1, 0])  # a small back-and-forth
        rows[:, 6] = 1.0
        done = 0
        t = time.perf_counter()
        while done < args.steps:
            result = executor.execute(ActionChunk(rows, "bench"), obs)
            done += max(1, result.receipt.executed_steps)
            obs = emb.observe(render=False)
        exec_rate = done / (time.perf_counter() - t)

        render, cpu, encode, size = [], [], [], []
        for _ in range(args.renders):
            t, c = time.perf_counter(), time.process_time()
            images = emb.observe(render=True).images
            t1 = time.perf_counter()
            cpu.append(time.process_time() - c)
            data = encode_jpeg(mosaic(images, emb.spec), quality=90)
            t2 = time.perf_counter()
            render.append(t1 - t)
            encode.append(t2 - t1)
            size.append(len(data))
        print(f"{name:<20} {build:9.2f}s {ms(float(np.median(resets))):>10} {ms(reset_render):>16} "
              f"{apply_rate:9.0f} {exec_rate:12.0f} {ms(float(np.median(render))):>14} "
              f"{ms(float(np.median(cpu))):>11} {ms(float(np.median(encode))):>10} "
              f"{np.median(size) / 1024:8.0f}")
    emb.close()


if __name__ == "__main__":
    main()
