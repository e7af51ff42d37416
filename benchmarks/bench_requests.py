"""Request building speed: a full zero-shot request (B=25 anchored slots, 50 triptych images).

Prints the time to build the provider-neutral request from already-encoded observations, the
time to turn it into a Responses payload (base64 images), and, next to them, the time to
``json.dumps`` that payload (an equally large JSON document). Target: build / dumps <= 1.5.

    python benchmarks/bench_requests.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import numpy as np  # noqa: E402

from roboicl_core.grammar import act_arguments  # noqa: E402
from roboicl_core.images import ImageCache  # noqa: E402
from roboicl_core.memory import SELECTORS  # noqa: E402
from roboicl_core.provider_kit import to_responses  # noqa: E402
from roboicl_core.requests import RequestBuilder  # noqa: E402
from roboicl_core.types import (  # noqa: E402
    ActCall,
    ArmSpec,
    ArmState,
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

H = 15
B = 25
T = 2500  # anchors every 100 steps: 24 separated anchor chunks + the latest = 50 images


def spec() -> EmbodimentSpec:
    joints = tuple(f"j{i}" for i in range(6))
    return EmbodimentSpec(
        name="bench_bimanual",
        description="Two 6-DoF arms.",
        arms=(
            ArmSpec("left", tuple("left_" + j for j in joints), "left_link6", "left_"),
            ArmSpec("right", tuple("right_" + j for j in joints), "right_link6", "right_"),
        ),
        cameras=(CameraSpec("cam_left_wrist"), CameraSpec("cam_head"), CameraSpec("cam_right_wrist")),
        head_camera="cam_head",
    )


def scene(step: int) -> dict[str, np.ndarray]:
    """Smooth synthetic 640x480 views (JPEG sizes close to rendered scenes, unlike noise)."""
    y, x = np.mgrid[0:480, 0:640]
    out = {}
    for k, name in enumerate(("cam_left_wrist", "cam_head", "cam_right_wrist")):
        img = np.zeros((480, 640, 3), np.uint8)
        img[..., 0] = (x * 255 // 640 + step) % 256
        img[..., 1] = (y * 255 // 480 + 40 * k) % 256
        img[..., 2] = 128
        cx, cy = 200 + (step * 3) % 240, 240
        img[(x - cx) ** 2 + (y - cy) ** 2 < 60**2] = (230, 40, 40)
        out[name] = img
    return out


def state(step: int) -> RobotState:
    return RobotState(
        {
            arm: ArmState(np.linspace(0, 1, 6) + step * 1e-3, 1.0, np.array([s, -0.3, 0.9, 1, 0, 0, 0.0]))
            for arm, s in (("left", -0.3), ("right", 0.3))
        }
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    sp = spec()
    task = TaskSpec("bench", sp.name, "Open", "Do the task.", "A benchmark task.", (Stage("done", 100),), T)
    boundaries = list(range(0, T - H + 1, H))
    obs = {s: Observation(s, state(s), scene(s)) for s in boundaries}
    rows = [[0.001] * sp.action_dim for _ in range(H)]
    interactions = []
    for s, e in zip(boundaries[:-1], boundaries[1:]):
        call = ActCall(f"call_{s}", act_arguments(rows, f"move toward the target, chunk at {s}"))
        receipt = ExecutionReceipt(s, e, H, H, H, "0" * 64, {}, {}, [], [e]).to_json()
        interactions.append(
            Interaction(s, e, (Exchange(call, receipt),), obs[s], obs[e], "note", H, H)
        )
    cache = ImageCache()
    builder = RequestBuilder(
        sp, task, H, train=None, runtime_calibration=None, selector=SELECTORS["anchored"](),
        slots=B, max_steps=T, image_cache=cache,
    )
    builder.check_budget()
    current = interactions[-1].end_observation

    t0 = time.perf_counter()
    request = builder.build(interactions, current, [])
    cold = time.perf_counter() - t0
    assert request.image_count == 50, request.image_count

    def timed(fn) -> float:
        samples = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t)
        return statistics.median(samples)

    build = timed(lambda: builder.build(interactions, current, []))
    wire = timed(lambda: to_responses(builder.build(interactions, current, []), "bench-model"))
    payload = to_responses(request, "bench-model")
    dumps = timed(lambda: json.dumps(payload))
    size = len(json.dumps(payload))
    jpeg = sum(len(p.jpeg) for p in request.images())

    print(f"request: {request.image_count} images ({jpeg / 1e6:.2f} MB JPEG), {len(request.messages)} messages, "
          f"{len(interactions)} committed interactions, payload {size / 1e6:.2f} MB JSON")
    print(f"first build (encodes 50 triptychs):      {cold * 1e3:8.1f} ms")
    print(f"build from cached image bytes (median):  {build * 1e3:8.2f} ms")
    print(f"build + Responses payload (base64):      {wire * 1e3:8.2f} ms")
    print(f"json.dumps of that payload:              {dumps * 1e3:8.2f} ms")
    print(f"ratio build / dumps:                     {build / dumps:8.2f}  (target <= 1.5)")
    print(f"ratio (build + wire) / dumps:            {wire / dumps:8.2f}")
    print(f"estimated cacheable share of input:      {request.cacheable_share:8.3f}")


if __name__ == "__main__":
    main()
