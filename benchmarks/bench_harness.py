"""Where a bimanual episode's wall time goes: physics, rendering, the model, and the harness.

Runs a short bimanual suite in this process (``model=scripted``, latency 0, video off) with timers
around the embodiment's ``apply`` (physics: the control step and its MuJoCo sub-steps), its
``render`` (one camera), its ``reset`` (building the layout's scene and letting it settle: simulator
work, counted neither as harness nor in physics + rendering), the model's ``start_episode`` and
``propose`` (the scripted expert's planning) and, inside the harness, the IK, the JPEG encoding and
the run-directory writes. The harness is everything else in the episode: validation, guards,
receipts, memory selection, request building, accounting and files. Prints seconds per category,
per call, and the harness as a share of physics + rendering (the issue's target is <= 25 %), and the
run directory's size per call by kind. Each thread keeps its own timers.

    MUJOCO_GL=egl python benchmarks/bench_harness.py [--tasks pick_by_language,swap_blocks] [--layouts 2]
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

SPENT: dict[str, float] = collections.defaultdict(float)
_LOCAL = threading.local()  # per thread, per open timer: time spent in timers opened inside it


def timed(owner: type | object, name: str, label: str) -> None:
    """Wrap ``owner.name`` so its own time counts as ``label``; time in a timed call nested inside it
    (the first frame a reset renders) counts as that call's label instead."""
    original = getattr(owner, name)

    @functools.wraps(original)
    def wrapper(*args, **kwargs):
        _NESTED = _LOCAL.__dict__.setdefault("open", [])
        _NESTED.append(0.0)
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            elapsed = time.perf_counter() - t0
            SPENT[label] += elapsed - _NESTED.pop()
            if _NESTED:
                _NESTED[-1] += elapsed

    setattr(owner, name, wrapper)


def run_dir_sizes(run_dir: Path) -> dict[str, int]:
    """Bytes in a run directory by kind: request images, request files, replies, and the rest."""
    sizes = dict.fromkeys(("images", "requests", "replies", "other"), 0)
    for path in run_dir.rglob("*"):
        if path.is_file():
            kind = path.parent.name if path.parent.name in ("requests", "replies") else "other"
            sizes["images" if path.parent.name == "blobs" else kind] += path.stat().st_size
    return sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="pick_by_language,swap_blocks")
    ap.add_argument("--layouts", type=int, default=2)
    args = ap.parse_args()

    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from roboicl_bimanual.embodiment import BimanualEmbodiment
    from roboicl_core import artifacts, images, plugins
    from roboicl_core.evaluate import run_suite
    from roboicl_core.settings import resolve
    from roboicl_models.scripted import ScriptedModel

    timed(BimanualEmbodiment, "apply", "physics")
    timed(BimanualEmbodiment, "render", "rendering")
    timed(BimanualEmbodiment, "reset", "scene reset")
    timed(ScriptedModel, "start_episode", "model")
    timed(ScriptedModel, "propose", "model")
    timed(BimanualEmbodiment, "solve_ik", "harness: IK")
    timed(images, "encode_mosaic", "harness: JPEG encoding")
    for method in ("request", "reply", "describe", "receipt", "step", "decision_frame", "close"):
        if hasattr(artifacts.EpisodeArtifacts, method):
            timed(artifacts.EpisodeArtifacts, method, "harness: run-directory writes")

    with tempfile.TemporaryDirectory() as tmp:
        with initialize_config_module("roboicl_conf", version_base="1.3"):
            cfg = compose("config", overrides=[
                "embodiment=bimanual", f"tasks=[{args.tasks}]", f"layouts={args.layouts}", "video=false",
                f"run_dir={tmp}/run", f"demo_store={tmp}/demos"])
        settings = resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())
        t0 = time.perf_counter()
        rows = run_suite(settings, progress=False)
        total = time.perf_counter() - t0
        sizes = run_dir_sizes(Path(tmp) / "run")
    walls = sum(r["wall_seconds"] for r in rows)
    calls = sum(r["model_calls"] for r in rows)
    measured = {k: v for k, v in SPENT.items()}
    inner = sum(v for k, v in measured.items() if k.startswith("harness: "))
    sim = measured.get("physics", 0.0) + measured.get("rendering", 0.0)
    harness = walls - sim - measured.get("model", 0.0) - measured.get("scene reset", 0.0)
    print(f"{len(rows)} episodes, {calls} calls, episode walls {walls:.2f} s (suite {total:.2f} s with set-up)")
    for label in ("physics", "rendering", "scene reset", "model", *sorted(k for k in measured if k.startswith("harness: "))):
        v = measured.get(label, 0.0)
        print(f"  {label:<32} {v:7.2f} s  {1000 * v / max(calls, 1):7.1f} ms/call")
    print(f"  {'harness: the rest':<32} {harness - inner:7.2f} s  {1000 * (harness - inner) / max(calls, 1):7.1f} ms/call")
    kb = {k: v / 1024 / max(calls, 1) for k, v in sizes.items()}
    print(f"run directory (video off) {sum(kb.values()):.1f} KB per call: "
          + ", ".join(f"{k} {v:.1f}" for k, v in kb.items()))
    print(f"harness {harness:.2f} s = {100 * harness / sim:.1f} % of physics + rendering ({sim:.2f} s); "
          f"{100 * harness / walls:.1f} % of the episode walls")


if __name__ == "__main__":
    main()
