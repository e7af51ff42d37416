"""Episodes in flight: wall time of one suite at ``concurrency=N`` against ``concurrency=1``.

Runs bimanual pick_by_language on 16 layouts with the scripted model answering after
``model.latency_s`` seconds (a VLM's thinking time), once sequentially and once with N worker
processes, in the same session, and prints the speed-up. It also checks that both runs agree:
the same results rows (score, success, calls, steps, input tokens) and byte-identical request
and receipt files. (The scripted model's cached-token estimate counts the requests one process
sent, so it is the one figure allowed to differ.)

    python benchmarks/bench_concurrency.py                 # 16 layouts, latency 3 s, N=8
    python benchmarks/bench_concurrency.py --layouts 8 --latency 1 --concurrency 4
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from roboicl_core.cpus import machine_cpus

SAME = ("score", "success", "model_calls", "steps", "tokens_in", "rejected_calls", "ended_by")


def run(out: Path, layouts: int, latency: float, concurrency: int, task: str) -> float:
    cmd = [sys.executable, "-m", "roboicl_core", "embodiment=bimanual", f"task={task}", f"layouts={layouts}",
           f"model.latency_s={latency}", f"concurrency={concurrency}", "video=false", f"hydra.run.dir={out}"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), LITELLM_LOCAL_MODEL_COST_MAP="True")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def rows(run_dir: Path) -> dict[str, dict]:
    return {r["key"]: r for r in map(json.loads, (run_dir / "results.jsonl").read_text().splitlines())}


def files(run_dir: Path) -> dict[str, bytes]:
    out = {}
    for path in sorted(run_dir.glob("episodes/*/requests/*.json")) + sorted(run_dir.glob("episodes/*/receipts.jsonl")):
        out[str(path.relative_to(run_dir))] = path.read_bytes()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--layouts", type=int, default=16)
    ap.add_argument("--latency", type=float, default=3.0)
    ap.add_argument("--concurrency", type=int, default=8)
    ap.add_argument("--task", default="pick_by_language")
    args = ap.parse_args()
    base = Path(tempfile.mkdtemp(prefix="bench_concurrency_"))
    seq = run(base / "c1", args.layouts, args.latency, 1, args.task)
    par = run(base / f"c{args.concurrency}", args.layouts, args.latency, args.concurrency, args.task)
    a, b = rows(base / "c1"), rows(base / f"c{args.concurrency}")
    differing = sorted(k for k in a if k not in b or any(a[k][f] != b[k][f] for f in SAME))
    fa, fb = files(base / "c1"), files(base / f"c{args.concurrency}")
    changed = sorted(k for k in fa if fa[k] != fb.get(k))
    calls = sum(r["model_calls"] for r in a.values())
    print(f"bimanual {args.task}, {args.layouts} layouts, {calls} calls, model.latency_s={args.latency}, "
          f"{machine_cpus()} CPUs")
    print(f"concurrency=1: {seq:.1f} s   concurrency={args.concurrency}: {par:.1f} s   "
          f"speed-up {seq / par:.2f}x")
    print(f"results rows that differ ({', '.join(SAME)}): {len(differing)} of {len(a)}"
          + (f" {differing}" if differing else ""))
    print(f"request and receipt files that differ: {len(changed)} of {len(fa)}"
          + (f" (first: {changed[0]})" if changed else ""))
    print(f"run directories: {base}")


if __name__ == "__main__":
    main()
