"""Pure replanning vs Jev-gated action reuse (paper §4.4, Tables 3 and 7) on two bimanual tasks.

Runs ``experiment=jev_gate`` once per condition through the normal suite runner (the same Hydra
config, settings resolution, gate construction and run directory as ``python -m roboicl_core``),
then prints per task: successes and paired completion time (Table 3), and calls, calls saved, API
seconds, tokens, gate votes / reused steps, gate milliseconds per call and wall time (Table 7).
The scripted model's noise, drift and latency stand in for an imperfect, slow VLM; its tokens are
estimates (marked *).

    MUJOCO_GL=egl python benchmarks/bench_gate.py                     # 2 tasks x 5 layouts x {none, jev}
    python benchmarks/bench_gate.py --layouts 2 --latency 0.1         # quicker
    python benchmarks/bench_gate.py --condition gate=none --condition gate=jev \\
        --condition "gate=jev max_reused_segments=null"               # any override sets
    python benchmarks/bench_gate.py --condition gate=none \\
        --condition "gate=jev_llm gate.model=openai/gpt-4.1-nano"     # a text model as the gate
    python benchmarks/bench_gate.py --from-runs multirun/bimanual-scripted   # tables from earlier runs
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from hydra import compose, initialize_config_module  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from roboicl_core import plugins  # noqa: E402
from roboicl_core.artifacts import read_jsonl  # noqa: E402
from roboicl_core.evaluate import RESULTS_JSONL, run_suite  # noqa: E402
from roboicl_core.settings import resolve  # noqa: E402
from roboicl_jev.report import comparison, table3, table7  # noqa: E402

DEFAULT_CONDITIONS = ("gate=none", "gate=jev")


def label(condition: str) -> str:
    return condition.replace("gate=", "").replace(" ", ",") or "default"


def dirname(condition: str) -> str:
    """A run-directory name Hydra's override grammar accepts (no ``=`` or ``,``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label(condition))


def compose_settings(overrides: list[str], run_dir: Path):
    from hydra_plugins.roboicl_searchpath import register

    register()  # plugin config directories, as the CLI sees them
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=["experiment=jev_gate", f"run_dir={run_dir}", *overrides])
    return resolve(OmegaConf.to_container(cfg, resolve=True), plugins.registry())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--condition", action="append", help="override set of one condition (repeatable); "
                    "the first is the baseline")
    ap.add_argument("--layouts", type=int, default=None, help="layouts 0..N-1 (default: the experiment's 5)")
    ap.add_argument("--latency", type=float, default=None, help="scripted model seconds per call")
    ap.add_argument("--noise", type=float, default=None, help="scripted model translation noise (m)")
    ap.add_argument("--drift", type=float, default=None, help="scripted model per-step drift (m)")
    ap.add_argument("--out", type=Path, default=None, help="keep run directories here (resumable)")
    ap.add_argument("--from-runs", type=Path, default=None, help="only print tables from <dir>/<condition>/")
    ap.add_argument("--json", action="store_true", help="also print the comparison as JSON")
    ap.add_argument("overrides", nargs="*", help="extra Hydra overrides for every condition")
    args = ap.parse_args()

    conditions = args.condition or list(DEFAULT_CONDITIONS)
    common = list(args.overrides)
    if args.layouts is not None:
        common.append(f"layouts={args.layouts}")
    for key, value in (("latency_s", args.latency), ("noise_m", args.noise), ("drift_m", args.drift)):
        if value is not None:
            common.append(f"model.{key}={value}")

    results: dict[str, list[dict]] = {}
    if args.from_runs is not None:
        # Any directory of run directories: this script's --out, or a Hydra multirun sweep.
        for path in sorted(args.from_runs.glob(f"*/{RESULTS_JSONL}")):
            rows = read_jsonl(path)
            if rows:
                results[path.parent.name] = rows
        if not results:
            raise SystemExit(f"no */{RESULTS_JSONL} under {args.from_runs}; point --from-runs at a run root.")
        pure = [c for c, rows in results.items() if rows[0].get("gate") == "none"]
        baseline = pure[0] if pure else next(iter(results))
        results = {baseline: results.pop(baseline), **results}
    else:
        root = args.out or Path(tempfile.mkdtemp(prefix="roboicl-bench-gate-"))
        for cond in conditions:
            run_dir = root / dirname(cond)
            settings = compose_settings([*common, *shlex.split(cond)], run_dir)
            print(f"# {label(cond)}: gate={settings.gate} {settings.gate_options or ''} H={settings.episode.horizon} "
                  f"P={settings.episode.plan_rows} max_reused_segments={settings.episode.max_reused_segments} "
                  f"model={settings.model_options} -> {run_dir}", file=sys.stderr)
            results[label(cond)] = run_suite(settings, progress=False)
        baseline = label(conditions[0])
    comp = comparison(results, baseline)
    print(f"## Table 3: complete-task success and paired completion time (baseline {baseline})\n")
    print(table3(comp, baseline))
    print("\n## Table 7: model use per condition (totals over the layouts; * = estimated tokens)\n")
    print(table7(comp))
    print()
    for task, e in comp.items():
        for c, t in e["conditions"].items():
            if c != baseline and t.get("calls_saved") is not None:
                ms = "-" if t["gate_ms_per_call"] is None else f"{t['gate_ms_per_call']:.3f} ms"
                print(f"{task}: {c} saves {100 * t['calls_saved']:.0f}% of model calls "
                      f"({e['conditions'][baseline]['model_calls']} -> {t['model_calls']}); gate overhead {ms} "
                      f"per call, {t['gate_seconds']:.3f} s in total, {t['gate_tokens']} gate tokens")
    if args.json:
        print(json.dumps(comp, indent=2, default=str))


if __name__ == "__main__":
    main()
