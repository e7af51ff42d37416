#!/usr/bin/env python3
"""Import a robomimic HDF5 dataset as demonstrations for the Franka Panda and build a TRAIN bundle.

    python examples/import_robomimic.py                          # writes a tiny Lift-like file first
    python examples/import_robomimic.py ~/data/lift/ph/image.hdf5 --count 3
    python examples/import_robomimic.py ~/data/lift/ph/image.hdf5 --count 3 --store ~/.cache/roboicl/demos

A robomimic file (``data/demo_N/{actions, obs/..., next_obs/...}``, robosuite conventions: xyzw
quaternions, gripper -1 open / +1 closed, images stored upside down) is read by
``roboicl_core.demo_import.RobomimicSource``. Each demonstration becomes a ``Trajectory`` in our
action space: world-frame EE increments from each observed pose to that step's target (robomimic's
absolute action dict when present, else the next observed pose) plus absolute gripper targets.
robomimic's ``agentview`` camera stands in for the Panda's ``third_person`` view.

Without a path the script writes a tiny robomimic-format file itself (two scripted straight-line
picks with drawn frames). Its motion is synthetic: it shows the import, it is no useful policy.
``--store DIR`` appends the imported demonstrations to a demonstration store, where
``ROBOICL_DEMO_STORE=DIR python -m roboicl_core embodiment=franka task=lift shots=K`` uses them as
its TRAIN context instead of recording new ones (use a real dataset for that).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from roboicl_core.demo_import import RobomimicSource
from roboicl_core.demo_store import DemoStore
from roboicl_core.demos import build_train_bundle
from roboicl_core.horizon import horizon_for
from roboicl_core.settings import auto_blocks
from roboicl_franka.embodiment import franka_spec
from roboicl_franka.tasks import TASK_SPECS

CAMERAS = {"third_person": "obs/agentview_image", "robot0_eye_in_hand": "obs/robot0_eye_in_hand_image"}
IMAGE = 84  # robomimic's usual image size


# --------------------------------------------------------------------------------------------------
# A tiny robomimic file (what robosuite + robomimic's dataset tools would write for Lift)
# --------------------------------------------------------------------------------------------------


def _pick_path(cube: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grip-point positions (N, 3) and gripper commands (N-1,) of a straight-line pick at ~8 mm/step."""
    above = cube + [0.0, 0.0, 0.10]
    grasp = cube + [0.0, 0.0, 0.005]
    lifted = cube + [0.0, 0.0, 0.15]
    points, closed = [start], []
    for goal, grip, hold in ((above, -1.0, 0), (grasp, -1.0, 0), (grasp, 1.0, 6), (lifted, 1.0, 0)):
        steps = max(1, int(np.ceil(np.linalg.norm(goal - points[-1]) / 0.008)))
        for s in range(1, steps + 1):
            points.append(points[-1] + (goal - points[-1]) / (steps - s + 1))
            closed.append(grip)
        for _ in range(hold):
            points.append(points[-1].copy())
            closed.append(grip)
    return np.array(points), np.array(closed)


def _frame(ee: np.ndarray, cube: np.ndarray, lifted: float, wrist: bool) -> np.ndarray:
    """A drawn 84x84 view: table, red cube, grey gripper marker (upright; robosuite flips it)."""
    img = np.full((IMAGE, IMAGE, 3), (150, 120, 90), np.uint8)
    img[: IMAGE // 3] = (60, 60, 70)  # the wall behind the table

    def px(p: np.ndarray) -> tuple[int, int]:
        scale = 260 if wrist else 160
        centre = ee if wrist else np.array([0.0, 0.0, 0.85])
        return (int(IMAGE / 2 - scale * (p[2] - centre[2]) + (0 if wrist else 10)),
                int(IMAGE / 2 + scale * (p[1] - centre[1]) + scale * 0.3 * (p[0] - centre[0])))
    r, c = px(cube + [0, 0, lifted])
    img[max(r - 4, 0): r + 4, max(c - 4, 0): c + 4] = (200, 30, 25)
    if not wrist:
        r, c = px(ee)
        img[max(r - 3, 0): r + 3, max(c - 2, 0): c + 2] = (210, 210, 215)
    return img


def write_tiny_robomimic(path: Path, demos: int = 2) -> Path:
    """A robomimic-format Lift file with ``demos`` scripted picks (delta OSC actions, next_obs)."""
    import h5py

    quat_down_xyzw = np.array([1.0, 0.0, 0.0, 0.0])  # gripper pointing straight down
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({
            "env_name": "Lift", "type": 1,
            "env_kwargs": {"robots": ["Panda"], "control_freq": 20,
                           "controller_configs": {"type": "OSC_POSE", "control_delta": True}},
        })
        names = []
        for k in range(demos):
            cube = np.array([0.01 * k, -0.02 + 0.03 * k, 0.83])
            pos, grip = _pick_path(cube, np.array([-0.10, 0.0, 1.00]))
            n = len(pos)
            # The cube rides with the closed gripper once it is above the grasp height.
            held = np.r_[False, grip > 0]
            z_cube = np.where(held, np.maximum(pos[:, 2] - (cube[2] + 0.005), 0.0), 0.0)
            quats = np.tile(quat_down_xyzw, (n, 1))
            joints = np.array([np.linspace(-0.3, 0.3, 7) + 0.2 * np.sin(0.05 * i) for i in range(n)])
            # robosuite's delta actions are scaled to [-1, 1] (0.05 m per unit) in the base frame.
            actions = np.zeros((n - 1, 7))
            actions[:, :3] = np.clip(np.diff(pos, axis=0) / 0.05, -1, 1)
            actions[:, 6] = grip
            agent = np.stack([_frame(pos[i], cube, z_cube[i], wrist=False)[::-1] for i in range(n)])
            hand = np.stack([_frame(pos[i], cube, z_cube[i], wrist=True)[::-1] for i in range(n)])
            obs = {"robot0_eef_pos": pos, "robot0_eef_quat": quats, "robot0_joint_pos": joints,
                   "agentview_image": agent, "robot0_eye_in_hand_image": hand}
            g = data.create_group(f"demo_{k}")
            g.attrs["num_samples"] = n - 1
            g.create_dataset("actions", data=actions)
            for key, arr in obs.items():
                g.create_dataset(f"obs/{key}", data=arr[:-1])
                g.create_dataset(f"next_obs/{key}", data=arr[1:])
            names.append(f"demo_{k}")
        f.create_dataset("mask/train", data=np.array(names, dtype="S"))
    return path


# --------------------------------------------------------------------------------------------------


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("path", nargs="?", help="robomimic HDF5 file (default: write a tiny one)")
    parser.add_argument("--count", type=int, default=2, help="demonstrations to import (K)")
    parser.add_argument("--task", default="lift", help="franka task the demonstrations belong to")
    parser.add_argument("--filter-key", default=None, help="robomimic mask, e.g. train or valid")
    parser.add_argument("--store", default=None, help="also append them to this demonstration store")
    args = parser.parse_args(argv)

    tasks = {t.name: t for t in TASK_SPECS}
    if args.task not in tasks:
        parser.error(f"--task {args.task!r} is not a franka task; use one of {', '.join(sorted(tasks))}")
    task = tasks[args.task]
    tmp = None
    if args.path is None:
        tmp = tempfile.TemporaryDirectory(prefix="roboicl-robomimic-")
        path = write_tiny_robomimic(Path(tmp.name) / "tiny_lift.hdf5")
        print(f"wrote a tiny robomimic file: {path}")
    else:
        path = Path(args.path).expanduser()

    spec = franka_spec().with_bounds(task.max_translation_m, task.max_rotation_rad)
    source = RobomimicSource(str(path), spec, task=task.name, embodiment=spec.name, cameras=CAMERAS,
                             filter_key=args.filter_key, count=args.count)
    trajectories = list(source.trajectories())
    for t in trajectories:
        steps = np.linalg.norm(t.actions[:, :3], axis=1)
        changes = np.flatnonzero(np.diff(t.actions[:, 6])) + 1
        print(f"{t.meta['demo']}: {t.num_frames} frames, {len(t.actions)} rows of d_a={t.actions.shape[1]}, "
              f"targets from {t.meta['targets']['arm']}, max step {1000 * steps.max():.1f} mm, "
              f"gripper changes at rows {changes.tolist()}, cameras {sorted(t.frames)}")

    horizon = horizon_for(task.step_limit)
    blocks = auto_blocks(len(trajectories))
    bundle = build_train_bundle(trajectories, spec, horizon, blocks)
    print(f"TRAIN bundle for {bundle.embodiment}/{bundle.task}: K={bundle.shots} x J={blocks} windows "
          f"of H={horizon} rows, {bundle.image_count} observation images in the request prefix")
    for episode in bundle.episodes:
        print(f"  {episode.episode_id}: window starts {list(episode.starts)} of {episode.num_frames} frames")

    if args.store:
        store = DemoStore(args.store)
        for t in trajectories:
            store.append(t, spec, provenance={"imported_from": str(path), "importer": "robomimic"})
        print(f"appended {len(trajectories)} demonstrations to {store.path(spec.name, task.name)} "
              f"({store.count(spec.name, task.name)} stored); run with: ROBOICL_DEMO_STORE={args.store} "
              f"python -m roboicl_core embodiment=franka task={task.name} shots={len(trajectories)}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
