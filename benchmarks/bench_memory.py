"""Bounded memory: one long episode (thousands of steps, B=25 anchored slots) with the scripted model.

The toy MuJoCo arm (tests/support/toy_arm.py) chases a target that moves on around a small circle each
time it is reached, so the episode never ends early; the real ``model=scripted`` expert answers
through the same act tool, validation, execution and request building as any model. Camera frames
are scaled up to ``--image WxH`` (default 640x480, one camera) so that a frame weighs what a real
one does (0.9 MB raw).

Prints, per window of the episode: resident memory (RSS) at the end of the window, the peak RSS so
far and the largest request (images). RSS should stay flat as the episode grows (before the
episode loop released encoded frames it grew by one raw frame per committed chunk); images per
request grow only while the B-1 fixed anchors are reached and never pass 2B. The last lines
compare the second half of the episode with the first.

    python benchmarks/bench_memory.py [--steps 3000] [--slots 25] [--image 640x480] [--memory anchored]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the toy arm is tests.support.toy_arm

import numpy as np  # noqa: E402

from roboicl_core.episode import EpisodeSettings, NullRecorder, run_episode  # noqa: E402
from roboicl_core.images import ImageCache  # noqa: E402
from roboicl_core.memory import SELECTORS  # noqa: E402
from roboicl_core.types import CameraSpec, Progress  # noqa: E402
from roboicl_models.scripted import ScriptedModel  # noqa: E402
from tests.support.toy_arm import IMAGE_H, IMAGE_W, REACH_RADIUS_M, REACH_TASK, TOY_ARM_SPEC, ToyArm  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


class ChasingArm(ToyArm):
    """The toy arm whose target jumps elsewhere when reached; renders frames of a chosen size.

    Rendering stays at the toy's 64x48 (software EGL is slow) and is scaled up by pixel repetition,
    with a step counter drawn in so that no two decision frames are identical.
    """

    def __init__(self, width: int, height: int) -> None:
        if width % IMAGE_W or height % IMAGE_H:
            raise SystemExit(f"--image must be a multiple of {IMAGE_W}x{IMAGE_H}, got {width}x{height}")
        super().__init__(spec=replace(TOY_ARM_SPEC, cameras=(CameraSpec("front", width, height, role="front view"),)))
        self.scale = (height // IMAGE_H, width // IMAGE_W)
        self.reached = 0
        self.home = self.ee_pose()[:3].copy()

    def render(self) -> np.ndarray:
        frame = np.repeat(np.repeat(super().render(), self.scale[0], axis=0), self.scale[1], axis=1)
        frame[:8, :64] = (self.step * 37) % 251  # a changing corner: every frame has new content
        return frame

    def reset(self, task, layout, seed):
        obs = super().reset(task, layout, seed)
        self.target = self.home + np.array([0.0, 0.06, 0.0])
        self.model.site_pos[self._target_site] = self.target
        return obs

    def progress(self) -> Progress:
        if float(np.linalg.norm(self.ee_pose()[:3] - self.target)) <= REACH_RADIUS_M:
            self.reached += 1
            # The next of 12 points on a 6 cm circle around the home tool pose: far from singular
            # poses, so the expert keeps executing full chunks instead of collecting rejections.
            angle = 2 * np.pi * self.reached / 12
            self.target = self.home + 0.06 * np.array([0.0, np.cos(angle), np.sin(angle)])
            self.model.site_pos[self._target_site] = self.target
        return Progress(score=0.0, stages=(), success=False)


class Probe(NullRecorder):
    """An EpisodeRecorder that samples memory and request size at every model call."""

    def __init__(self, arm: ChasingArm) -> None:
        self.arm = arm
        self.samples: list[tuple[int, float, int]] = []  # (step, RSS MB, images in the request)

    def request(self, index, request) -> None:
        self.samples.append((self.arm.step, rss_mb(), request.image_count))

    def reply(self, index, reply) -> None:
        pass

    def receipt(self, index, receipt, kind) -> None:
        pass

    def decision_frame(self, observation) -> None:
        pass

    def step(self, step, progress) -> None:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--slots", type=int, default=25)
    ap.add_argument("--image", default="640x480")
    ap.add_argument("--memory", default="anchored", choices=sorted(SELECTORS))
    ap.add_argument("--windows", type=int, default=6)
    args = ap.parse_args()
    width, height = (int(v) for v in args.image.lower().split("x"))

    arm = ChasingArm(width, height)
    probe = Probe(arm)
    start_rss = rss_mb()
    t0 = time.perf_counter()
    task = replace(REACH_TASK, step_limit=args.steps)
    result = run_episode(arm, task, 0, 0, ScriptedModel(), SELECTORS[args.memory](),
                         EpisodeSettings(slots=args.slots, image_cap=2 * args.slots + 1),
                         image_cache=ImageCache(), recorder=probe, episode_id="bench")
    wall = time.perf_counter() - t0
    arm.close()

    print(f"episode: {result.steps} steps, H={result.horizon}, B={args.slots} ({args.memory}), "
          f"{result.model_calls} model calls, {result.executed_chunks} chunks, {result.safety_holds} safety holds, "
          f"{arm.reached} targets reached, {width}x{height} frames, {wall:.1f} s")
    print(f"RSS before the episode: {start_rss:.1f} MB")
    print(f"{'steps':>13} {'calls':>6} {'RSS MB':>8} {'peak MB':>8} {'max images':>11}")
    edges = np.linspace(0, args.steps, args.windows + 1).astype(int)
    for lo, hi in zip(edges[:-1], edges[1:]):
        window = [s for s in probe.samples if lo <= s[0] < hi]
        if window:
            so_far = max(s[1] for s in probe.samples if s[0] < hi)
            print(f"{lo:>6}-{hi:<6} {len(window):>6} {window[-1][1]:>8.1f} {so_far:>8.1f} "
                  f"{max(s[2] for s in window):>11}")
    first = [s for s in probe.samples if s[0] < args.steps // 2]
    second = [s for s in probe.samples if s[0] >= args.steps // 2]
    print(f"peak RSS {peak_mb():.1f} MB; max images per request {max(s[2] for s in probe.samples)} "
          f"(cap {2 * args.slots + 1})")
    growth = max(s[1] for s in second) - max(s[1] for s in first)
    print(f"RSS: first half max {max(s[1] for s in first):.1f} MB, second half max {max(s[1] for s in second):.1f} MB "
          f"({growth:+.1f} MB, {growth / max(1, len(second)):+.2f} MB per call); images: first half max "
          f"{max(s[2] for s in first)}, second half max {max(s[2] for s in second)}")


if __name__ == "__main__":
    main()
