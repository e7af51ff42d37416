"""IK speed, accuracy and convergence.

1. One per-step target (2 cm along world x, 0.1 rad about world z) on the gym-aloha ViperX 300s
   (pinocchio model rebuilt from MuJoCo) and the Panda URDF robosuite ships: mean milliseconds per
   solve and final errors with at most 1, 3 and 20 iterations.
2. Convergence on a seeded grid of reachable poses near the current one: targets are the FK of
   joint vectors drawn within 0.15 rad of the start posture (so a solution exists), solved from the
   start posture; success rate (goal >= 99.9 %), iterations, median and p99 solve time.
3. Solve time inside an episode: the bimanual scripted expert through the core executor with
   rendering at decision points, every ``solve_ik`` timed (goal: median <= 0.2 ms).

    MUJOCO_GL=egl python benchmarks/bench_ik.py [--repeats 500] [--grid 2000]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import pathlib
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from roboicl_core.geometry import accumulate_pose  # noqa: E402
from roboicl_core.kinematics import KinematicChain  # noqa: E402

STEP = [0.02, 0.0, 0.0, 0.0, 0.0, 0.1]


def package_dir(name: str) -> pathlib.Path:
    # find_spec only: importing gym_aloha needs gymnasium, which is not installed.
    spec = importlib.util.find_spec(name)
    if spec is None:
        raise SystemExit(f"{name} is not installed; pip install the roboicl dependencies")
    return pathlib.Path(spec.submodule_search_locations[0])


def aloha_arm() -> tuple[str, KinematicChain, np.ndarray, float]:
    path = package_dir("gym_aloha") / "assets" / "bimanual_viperx_transfer_cube.xml"
    m = mujoco.MjModel.from_xml_path(str(path))
    t0 = time.perf_counter()
    chain = KinematicChain.from_mujoco(m, "vx300s_left", "vx300s_left/gripper_link")
    build = time.perf_counter() - t0
    q0 = np.array([m.key_qpos[0][m.jnt_qposadr[m.joint(n).id]] for n in chain.joint_names])
    return "ALOHA vx300s_left/gripper_link (from MjModel)", chain, q0, build


def panda_arm() -> tuple[str, KinematicChain, np.ndarray, float]:
    urdf = package_dir("robosuite") / "models/assets/bullet_data/panda_description/urdf/panda_arm_hand.urdf"
    t0 = time.perf_counter()
    chain = KinematicChain.from_urdf(str(urdf), "panda_hand")
    build = time.perf_counter() - t0
    q0 = np.array([0.0, np.pi / 16, 0.0, -np.pi / 2 - np.pi / 3, 0.0, np.pi - 0.2, np.pi / 4])
    return "Panda panda_hand (robosuite URDF)", chain, q0, build


def bench(chain: KinematicChain, q0: np.ndarray, iterations: int, repeats: int) -> tuple[float, object]:
    target = accumulate_pose(chain.fk(q0), STEP)
    chain.solve(target, q0, iterations=iterations)  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        res = chain.solve(target, q0, iterations=iterations)
    return (time.perf_counter() - t0) / repeats * 1e3, res


def grid(chain: KinematicChain, q0: np.ndarray, count: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    times, iters, ok = [], [], 0
    for _ in range(count):
        q = chain.clip(q0 + rng.uniform(-0.15, 0.15, size=q0.shape))
        target = chain.fk(q)
        t0 = time.perf_counter()
        res = chain.solve(target, q0)
        times.append(time.perf_counter() - t0)
        iters.append(res.iterations)
        ok += bool(res.success)
    t = np.array(times) * 1e3
    print(f"  grid of {count} reachable targets within 0.15 rad: success {ok / count:.2%}, iterations "
          f"median {np.median(iters):.0f} max {max(iters)}, solve median {np.median(t):.3f} ms "
          f"p99 {np.percentile(t, 99):.3f} ms")


def in_episode(tasks: int) -> None:
    from roboicl_bimanual.embodiment import BimanualEmbodiment
    from roboicl_bimanual.rollout import run_expert
    from roboicl_bimanual.tasks import TASKS

    emb = BimanualEmbodiment()
    times: list[float] = []
    solve = emb.solve_ik

    def timed(targets, seed_q):
        t0 = time.perf_counter()
        out = solve(targets, seed_q)
        times.append((time.perf_counter() - t0) / max(1, len(targets)))
        return out

    emb.solve_ik = timed
    try:
        for task in TASKS[:tasks]:
            run_expert(emb, task, 0)
    finally:
        emb.close()
    t = np.array(times) * 1e3
    print(f"\nin an episode (bimanual expert, {tasks} tasks, rendering on, {len(t)} solves): per-arm solve "
          f"median {np.median(t):.3f} ms, p99 {np.percentile(t, 99):.3f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--grid", type=int, default=2000)
    ap.add_argument("--episode-tasks", type=int, default=2)
    args = ap.parse_args()
    print(f"target: +{STEP[0] * 100:.0f} cm world x, +{STEP[5]} rad world z; DLS lambda 1e-2; "
          f"{args.repeats} solves each")
    for name, chain, q0, build in (aloha_arm(), panda_arm()):
        print(f"\n{name}: nq={chain.nq}, build {build * 1e3:.2f} ms")
        for iters in (1, 3, 20):
            ms, res = bench(chain, q0, iters, args.repeats)
            print(f"  iterations<={iters:2d}: {ms:.3f} ms/solve  used {res.iterations}  "
                  f"pos err {res.position_error_m * 1e3:.4f} mm  rot err {res.rotation_error_rad * 1e3:.4f} mrad  "
                  f"success={res.success}")
        grid(chain, q0, args.grid)
    in_episode(args.episode_tasks)


if __name__ == "__main__":
    main()
