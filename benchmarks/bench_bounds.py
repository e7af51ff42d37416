"""Are the published per-step bounds executable? The share of rows executed at 90 % and 100 % of them.

For each embodiment, arm and world axis, ``roboicl_core.probes.bound_probe`` sends chunks of H rows
at a fraction of the published bound, alternating direction between calls (+ - - +) so the arm stays
in free space, through the core executor. Goal: >= 95 % executed at 90 % of the bound everywhere.
Also printed: the mean EE tracking residual of the probed arm (mm) and the first refusal seen.

    MUJOCO_GL=egl python benchmarks/bench_bounds.py [--calls 12] [--horizon 5] [--embodiment franka]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from roboicl_core.probes import AXES, bound_probe  # noqa: E402


def embodiments(names: list[str]):
    for name in names:
        if name == "franka":
            from roboicl_franka.embodiment import FrankaEmbodiment
            from roboicl_franka.tasks import franka_task

            yield name, FrankaEmbodiment(width=64, height=48), franka_task("lift").spec
        elif name == "bimanual":
            from roboicl_bimanual.embodiment import BimanualEmbodiment
            from roboicl_bimanual.tasks import TASKS

            yield name, BimanualEmbodiment(render=False), TASKS[0]
        else:
            raise SystemExit(f"unknown embodiment {name!r}; pick franka or bimanual")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=12)
    ap.add_argument("--horizon", type=int, default=5)
    ap.add_argument("--embodiment", action="append", help="franka and/or bimanual (default: both)")
    args = ap.parse_args()
    names = args.embodiment or ["franka", "bimanual"]
    worst = 1.0
    print(f"{'embodiment':<10} {'arm':<6} {'axis':<4} {'bound':>10} {'90 %':>7} {'100 %':>7} "
          f"{'residual mm':>12}  first refusal")
    for name, emb, task in embodiments(names):
        try:
            for a, arm in enumerate(emb.spec.arms):
                for axis, label in enumerate(AXES):
                    p90 = bound_probe(emb, task, a, axis, 0.9, calls=args.calls, horizon=args.horizon)
                    p100 = bound_probe(emb, task, a, axis, 1.0, calls=args.calls, horizon=args.horizon)
                    worst = min(worst, p90.executed_share)
                    unit = "m" if axis < 3 else "rad"
                    print(f"{name:<10} {arm.name:<6} {label:<4} {p90.bound:>6g} {unit:<3} "
                          f"{p90.executed_share:>6.1%} {p100.executed_share:>7.1%} "
                          f"{1000 * p90.mean_residual_m:>12.2f}  {p90.first_refusal or p100.first_refusal or '-'}")
        finally:
            emb.close()
    print(f"worst share at 90 % of the bound: {worst:.1%} (goal >= 95 %)")


if __name__ == "__main__":
    main()
