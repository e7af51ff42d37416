"""Noise robustness: score, calls and input tokens per task against the noise-free twin.

Runs the bimanual suite (``tasks=all``) with the attentive scripted model, noise-free and at each
noise level, then prints per task the mean score, calls and input tokens per episode, the worst
episode's calls against its noise-free twin (same task and layout), and the totals' ratios:

    python benchmarks/bench_noise.py                       # layouts=4, 5 mm and 10 mm, noise_kind=call
    python benchmarks/bench_noise.py --kind row --levels 0.005
    python benchmarks/bench_noise.py --reuse DIR           # keep run directories in DIR, resume them

The issue's goals for 5 mm: no episode above 3x its twin's calls, total tokens <= 1.5x, Overall >= 90.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path


def run_suite(out: Path, embodiment: str, layouts: int, noise: float, kind: str) -> list[dict]:
    cmd = [sys.executable, "-m", "roboicl_core", f"embodiment={embodiment}", "tasks=all",
           f"layouts={layouts}", "model=scripted", f"model.noise_m={noise}", f"model.noise_kind={kind}",
           f"hydra.run.dir={out}"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), LITELLM_LOCAL_MODEL_COST_MAP="True")
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line.strip()]


def per_task(rows: list[dict]) -> dict[str, dict[str, float]]:
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[r["task"]].append(r)
    return {t: {"score": sum(r["score"] for r in g) / len(g),
                "calls": sum(r["model_calls"] for r in g) / len(g),
                "tokens": sum(r["tokens_in"] for r in g) / len(g) / 1e6} for t, g in sorted(groups.items())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--embodiment", default="bimanual")
    ap.add_argument("--layouts", type=int, default=4)
    ap.add_argument("--levels", type=float, nargs="+", default=[0.005, 0.01])
    ap.add_argument("--kind", default="call", choices=["row", "target", "call"])
    ap.add_argument("--reuse", type=Path, help="directory for the run directories (kept; reruns resume)")
    args = ap.parse_args()
    base = args.reuse or Path(tempfile.mkdtemp(prefix="bench_noise_"))
    levels = [0.0, *args.levels]
    runs = {n: run_suite(base / f"{args.embodiment}_{args.kind}_{n:g}", args.embodiment, args.layouts, n,
                         args.kind) for n in levels}
    twin = {(r["task"], r["layout"]): r for r in runs[0.0]}
    tables = {n: per_task(rows) for n, rows in runs.items()}
    tag = " / ".join(f"{n * 1000:g} mm" for n in levels)
    print(f"{args.embodiment}, tasks=all, layouts={args.layouts}, noise_kind={args.kind}; columns: {tag}\n")
    print("| task | score | calls / episode | input tokens (M/ep) | worst calls vs twin |")
    print("|---|---|---|---|---|")
    for task in tables[0.0]:
        worst = []
        for n in args.levels:
            ratios = [r["model_calls"] / twin[(r["task"], r["layout"])]["model_calls"]
                      for r in runs[n] if r["task"] == task]
            worst.append(f"{max(ratios):.1f}x")
        cells = [" / ".join(f"{tables[n][task][k]:.{d}f}" for n in levels)
                 for k, d in (("score", 1), ("calls", 1), ("tokens", 2))]
        print(f"| {task} | {' | '.join(cells)} | {' / '.join(worst)} |")
    print()
    free_calls = sum(r["model_calls"] for r in runs[0.0])
    free_tokens = sum(r["tokens_in"] for r in runs[0.0])
    for n in levels:
        rows = runs[n]
        overall = sum(t["score"] for t in tables[n].values()) / len(tables[n])
        calls, tokens = sum(r["model_calls"] for r in rows), sum(r["tokens_in"] for r in rows)
        worst = max(r["model_calls"] / twin[(r["task"], r["layout"])]["model_calls"] for r in rows)
        ended = defaultdict(int)
        for r in rows:
            ended[r.get("ended_by") or "?"] += 1
        print(f"{n * 1000:g} mm: Overall {overall:.1f}; calls {calls} ({calls / free_calls:.2f}x); "
              f"input tokens {tokens / 1e6:.1f} M ({tokens / free_tokens:.2f}x); worst episode "
              f"{worst:.1f}x its twin's calls; ended by "
              + ", ".join(f"{k} {v}" for k, v in sorted(ended.items())))
    print(f"\nrun directories: {base}")


if __name__ == "__main__":
    main()
