"""Small synthetic embodiments, observations, interactions and demonstrations for the grammar,
memory, demo, request and wire-format tests (tiny 8x6 images, no simulator)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from roboicl_core.demos import Trajectory
from roboicl_core.images import encode_jpeg
from roboicl_core.types import (
    ActCall,
    ArmSpec,
    ArmState,
    CameraCalibration,
    CameraSpec,
    EmbodimentSpec,
    Exchange,
    ExecutionReceipt,
    Interaction,
    Observation,
    RobotState,
    Stage,
    TaskSpec,
)

W, H = 8, 6


def bimanual_spec(width: int = W, height: int = H) -> EmbodimentSpec:
    joints = tuple(f"j{i}" for i in range(6))
    return EmbodimentSpec(
        name="toy_bimanual",
        description="Two 6-DoF arms facing a table.",
        arms=(
            ArmSpec("left", tuple(f"left_{j}" for j in joints), "left_link6", "left_"),
            ArmSpec("right", tuple(f"right_{j}" for j in joints), "right_link6", "right_"),
        ),
        cameras=(
            CameraSpec("cam_left_wrist", width, height, "left wrist"),
            CameraSpec("cam_head", width, height, "head"),
            CameraSpec("cam_right_wrist", width, height, "right wrist"),
        ),
        head_camera="cam_head",
    )


def franka_spec(width: int = W, height: int = H) -> EmbodimentSpec:
    return EmbodimentSpec(
        name="toy_franka",
        description="One 7-DoF Franka Panda arm at a table.",
        arms=(ArmSpec("arm", tuple(f"joint{i}" for i in range(1, 8)), "right_hand", ""),),
        cameras=(CameraSpec("agentview", width, height, "front"), CameraSpec("eye_in_hand", width, height, "wrist")),
        head_camera="agentview",
    )


def toy_task(spec: EmbodimentSpec, step_limit: int = 700) -> TaskSpec:
    return TaskSpec(
        name="put_bottles",
        embodiment=spec.name,
        category="Long-Horizon",
        instruction="Put the bottles into the dustbin.",
        description="Two bottles stand on the table; drop both into the bin.",
        stages=(Stage("first", 50, "one bottle in the bin"), Stage("both", 100, "both bottles in the bin")),
        step_limit=step_limit,
    )


def calibration(camera: str = "cam_head", width: int = W, height: int = H, shift: float = 0.0) -> CameraCalibration:
    K = np.array([[288.13, 0, width / 2], [0, 288.13, height / 2], [0, 0, 1]])
    T = np.array([[1, 0, 0, 0], [0, 0.866, -0.5, -0.41 + shift], [0, 0.5, 0.866, 1.308], [0, 0, 0, 1]])
    return CameraCalibration(camera, K, T, width, height)


def robot_state(spec: EmbodimentSpec, t: float) -> RobotState:
    arms = {}
    for i, arm in enumerate(spec.arms):
        side = -0.3 if i == 0 else 0.3
        arms[arm.name] = ArmState(
            joints=np.round(np.linspace(0.1, 0.6, arm.dof) + 0.001 * t, 6),
            gripper=1.0,
            ee_pose=np.array([side, -0.29 + 0.001 * t, 0.9, 1.0, 0.0, 0.0, 0.0]),
        )
    return RobotState(arms)


def images(spec: EmbodimentSpec, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {c.name: rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8) for c in spec.cameras}


def observation(spec: EmbodimentSpec, step: int) -> Observation:
    return Observation(step, robot_state(spec, step), images(spec, step))


def receipt(s: int, e: int, predicted: int) -> dict:
    return ExecutionReceipt(
        start_step=s, end_step=e, predicted_steps=predicted, dispatched_steps=predicted,
        executed_steps=e - s, ledger_sha256="0" * 64, last_submitted_command={}, latest_tracking={},
        controller_events=[], sampled_steps=[e],
    ).to_json()


def act_call(spec: EmbodimentSpec, call_id: str, rows: int, note: str) -> ActCall:
    args = {"actions": [[0.0] * spec.action_dim for _ in range(rows)], "execution_note": note}
    return ActCall(call_id, json.dumps(args, separators=(",", ":")))


def chain(spec: EmbodimentSpec, boundaries: Sequence[int], horizon: int = 15) -> list[Interaction]:
    """Committed interactions over consecutive boundaries, sharing observation objects as the loop does."""
    obs = {b: observation(spec, b) for b in boundaries}
    out = []
    for s, e in zip(boundaries[:-1], boundaries[1:]):
        call = act_call(spec, f"call_{s}_{e}", horizon, f"note {s}->{e}")
        out.append(
            Interaction(
                start_step=s, end_step=e, exchanges=(Exchange(call, receipt(s, e, horizon)),),
                start_observation=obs[s], end_observation=obs[e], execution_note=f"note {s}->{e}",
                predicted_steps=horizon, executed_steps=e - s, controller_interrupted=(e - s) < horizon,
            )
        )
    return out


def paper_boundaries() -> list[int]:
    """Chunk boundaries giving the released request's retained intervals (T=700, B=5, H=15)."""
    b = list(range(0, 121, 15)) + [133]
    b += list(range(148, 269, 15))
    b += list(range(283, 419, 15))
    b += list(range(433, 659, 15)) + [672, 687]
    return b


def trajectory(
    spec: EmbodimentSpec, n: int, *, source_id: str = "demo-0", bad_rows: Sequence[int] = (),
    step: float = 0.01, seed: int = 0, calib: CameraCalibration | None = None,
) -> Trajectory:
    """A smooth demonstration of ``n`` observations; ``bad_rows`` exceed the translation bound."""
    from roboicl_core.geometry import accumulate_pose

    rng = np.random.default_rng(seed)
    d_a = spec.action_dim
    actions = np.zeros((n - 1, d_a))
    for i in range(len(spec.arms)):
        sl = spec.arm_slice(i)
        actions[:, sl.start : sl.start + 3] = rng.uniform(-1, 1, (n - 1, 3)) * step / 2
        actions[:, sl.start + 3 : sl.start + 6] = rng.uniform(-1, 1, (n - 1, 3)) * 0.05
        actions[:, sl.start + 6] = (np.arange(n - 1) < (n - 1) // 2).astype(float)
    for f in bad_rows:
        actions[f, 0] = 0.05
    states = [robot_state(spec, 0)]
    for f in range(n - 1):
        arms = {}
        for i, arm in enumerate(spec.arms):
            sl = spec.arm_slice(i)
            prev = states[-1].arms[arm.name]
            arms[arm.name] = ArmState(
                prev.joints + 0.001, float(actions[f, sl.start + 6]),
                accumulate_pose(prev.ee_pose, actions[f, sl.start : sl.start + 6]),
            )
        states.append(RobotState(arms))
    frames = {
        c.name: [encode_jpeg(images(spec, 1000 * seed + f)[c.name]) for f in range(n)] for c in spec.cameras
    }
    cal = {spec.head_camera: calib or calibration(spec.head_camera)} if spec.head_camera else {}
    return Trajectory(
        source_id=source_id, task="put_bottles", embodiment=spec.name, states=states, actions=actions,
        frames=frames, calibration=cal, layout=10_000 + seed, seed=seed, success=True,
    )
