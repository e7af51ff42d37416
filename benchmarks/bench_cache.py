"""True prompt-cache reuse against the cached share a run reports.

For every episode of each run directory it reads the requests exactly as sent (``requests/NNNN.json``)
and measures what a provider could really reuse: the longest prefix (instructions + tool, then whole
messages, compared byte for byte) each request shares with a request sent before it in the run, in
OpenAI's granularity (nothing below 1,024 tokens, then 128-token steps), weighted by the project's
token estimate. Beside it: the share the replies report (``usage.cached_input_tokens /
input_tokens``; provider counters for real models, the offline estimate for ``scripted``) and the
share inside the request's own cache marks (what an optimistic estimate counts), and the ceiling:
the share of the request already sent in the previous request in any position (1 - fresh tokens /
total), which no memory layout showing the same content can beat, since what a call adds (its act
call, receipt and result observation) is new. Figures for all calls and for calls >= 6 (the
reference harness measured 91.4-94.3 % from provider counters).

    python benchmarks/bench_cache.py RUN_DIR [RUN_DIR ...]
    python benchmarks/bench_cache.py --run      # franka lift K=3, bimanual swap_blocks K=1, build_tower K=0
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from roboicl_core.prompt_cache import provider_granularity, shared_prefix_tokens
from roboicl_core.request_files import read_requests

RUNS = (
    ("franka lift K=3", ["embodiment=franka", "task=lift", "shots=3", "layouts=2"]),
    ("bimanual swap_blocks K=1", ["embodiment=bimanual", "task=swap_blocks", "shots=1", "layouts=2"]),
    ("bimanual build_tower K=0", ["embodiment=bimanual", "task=build_tower", "shots=0", "layouts=2"]),
)


def _message_tokens(message: dict) -> int:
    if "parts" in message:
        n = 0.0
        for p in message["parts"]:
            if p.get("type") == "text":
                n += len(p["text"].encode()) / 4
            else:
                w, h = p.get("width"), p.get("height")
                n += math.ceil(w * h / 750) if w and h else 1024
        return int(math.ceil(n))
    text = message.get("arguments") or message.get("output") or ""
    return int(math.ceil((len(text.encode()) + len(message.get("call_id", ""))) / 4))


def fingerprint(request: dict) -> list[tuple[bytes, int]]:
    head = (request["instructions"] + "\x00" + json.dumps(request["tool"], sort_keys=True)).encode()
    head_tokens = math.ceil((len(request["instructions"].encode()) + len(json.dumps(request["tool"]))) / 4)
    out = [(hashlib.sha256(head).digest(), head_tokens)]
    for m in request["messages"]:
        body = json.dumps(m, sort_keys=True, separators=(",", ":")).encode()
        out.append((hashlib.sha256(body).digest(), _message_tokens(m)))
    return out


def _marked_share(request: dict, fp) -> float:
    stable = int(request.get("stable_length") or 0)
    total = sum(t for _, t in fp)
    return sum(t for _, t in fp[: stable + 1]) / total if total else 0.0


def measure(run_dir: Path, remembered: int = 8) -> dict:
    seen: list = []
    rows = []
    for ep in sorted((run_dir / "episodes").iterdir()):
        for index, request in sorted(read_requests(ep).items()):
            reply_path = ep / "replies" / f"{index:04d}.json"
            usage = json.loads(reply_path.read_text()).get("usage", {}) if reply_path.exists() else {}
            fp = fingerprint(request)
            total = sum(t for _, t in fp)
            best = max((shared_prefix_tokens(fp, s) for s in seen[-remembered:]), default=0)
            before = {d for d, _ in seen[-1]} if seen and index != 0 else set()
            fresh = sum(t for d, t in fp if d not in before)
            seen.append(fp)
            reported = (usage.get("cached_input_tokens") or 0) / usage["input_tokens"] if usage.get("input_tokens") else None
            rows.append({"call": index, "measured": provider_granularity(best) / total,
                         "reported": reported, "marked": _marked_share(request, fp),
                         "ceiling": provider_granularity(total - fresh) / total})
    return {"rows": rows}


def _summary(label: str, rows: list[dict]) -> str:
    def mean(key, sel):
        vals = [r[key] for r in sel if r[key] is not None]
        return sum(vals) / len(vals) if vals else float("nan")

    late = [r for r in rows if r["call"] >= 6]
    return (f"{label:<28} calls {len(rows):>4}  measured {mean('measured', rows):.3f} (calls>=6 {mean('measured', late):.3f})"
            f"  reported {mean('reported', rows):.3f} ({mean('reported', late):.3f})"
            f"  marked-prefix {mean('marked', rows):.3f} ({mean('marked', late):.3f})"
            f"  ceiling {mean('ceiling', rows):.3f} ({mean('ceiling', late):.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dirs", nargs="*", type=Path)
    ap.add_argument("--run", action="store_true", help="run the three reference configurations first")
    args = ap.parse_args()
    targets = [(str(p), p) for p in args.run_dirs]
    if args.run:
        base = Path(tempfile.mkdtemp(prefix="bench_cache_"))
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
        for i, (label, overrides) in enumerate(RUNS):
            out = base / f"run{i}"
            subprocess.run([sys.executable, "-m", "roboicl_core", *overrides, "video=false",
                            f"hydra.run.dir={out}"], check=True, env=env, stdout=subprocess.DEVNULL)
            targets.append((label, out))
    if not targets:
        ap.error("give run directories or --run")
    for label, path in targets:
        print(_summary(label, measure(path)["rows"]))


if __name__ == "__main__":
    main()
