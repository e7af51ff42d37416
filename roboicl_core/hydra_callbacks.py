"""Hydra callbacks: gather a multirun's jobs into one comparison table when the sweep ends."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .artifacts import atomic_write_json, atomic_write_text, read_jsonl
from .report import summarise


def gather(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """One summary row per job directory (``<sweep>/<overrides>/results.jsonl``)."""
    sweep_dir = Path(sweep_dir)
    rows = []
    for results in sorted(sweep_dir.glob("*/results.jsonl")):
        episodes = read_jsonl(results)
        if not episodes:
            continue
        s = summarise(episodes)
        first = episodes[0]
        rows.append({
            "job": results.parent.name,
            "shots": first["shots"],
            "blocks_per_demo": first["blocks_per_demo"],
            "memory_slots": first["memory_slots"],
            "memory": first["memory"],
            "gate": first["gate"],
            "model": first["model"],
            "episodes": s["episodes"],
            "overall": s["overall"],
            "tasks": {k: v["mean_score"] for k, v in s["tasks"].items()},
            "model_calls": s["resources"]["model_calls"],
            "tokens_in": s["resources"]["tokens_in"],
            "tokens_cached": s["resources"]["tokens_cached"],
            "wall_seconds": s["resources"]["wall_seconds"],
        })
    return rows


def comparison_markdown(rows: list[dict[str, Any]]) -> str:
    tasks = sorted({t for r in rows for t in r["tasks"]})
    head = ["job", "K", "J", "B", "memory", "gate", "episodes", "Overall", *tasks, "calls", "tokens in",
            "cached", "wall s"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["job"], r["shots"], r["blocks_per_demo"], r["memory_slots"], r["memory"], r["gate"],
                 r["episodes"], f"{r['overall']:.1f}" if r["overall"] is not None else "-",
                 *[f"{r['tasks'][t]:.1f}" if r["tasks"].get(t) is not None else "-" for t in tasks],
                 r["model_calls"], r["tokens_in"], r["tokens_cached"], f"{r['wall_seconds']:.1f}"]
        out.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "# Multirun comparison\n\n" + "\n".join(out) + "\n"


def write_comparison(sweep_dir: str | Path) -> list[dict[str, Any]]:
    rows = gather(sweep_dir)
    atomic_write_json(Path(sweep_dir) / "comparison.json", rows)
    atomic_write_text(Path(sweep_dir) / "comparison.md", comparison_markdown(rows))
    return rows


class GatherResults(Callback):
    """Writes ``comparison.md`` / ``comparison.json`` into the sweep directory at the end of ``-m``."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        rows = write_comparison(config.hydra.sweep.dir)
        if rows:
            print(comparison_markdown(rows))


class RedactSecrets(Callback):
    """Redacts credentials from the files Hydra saves (``.hydra/*.yaml``, a sweep's ``multirun.yaml``).

    Hydra writes the composed config and the command-line overrides before the job starts, so a
    literal ``model.api_key=...`` would sit there in plain text; the job's own files are scrubbed
    by ``artifacts`` once the key is registered here.
    """

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        from omegaconf import OmegaConf

        from .artifacts import config_secrets, redact_text, register_secrets

        data = OmegaConf.to_container(config, resolve=False)
        data.pop("hydra", None)
        register_secrets(config_secrets(data))
        paths: list[Path] = []
        subdir = config.hydra.output_subdir
        if subdir is not None:
            paths += list((Path(config.hydra.runtime.output_dir) / str(subdir)).glob("*.yaml"))
        if str(config.hydra.mode).endswith("MULTIRUN"):
            # The launcher saved the sweep's overrides (a literal key included) before any job ran.
            paths.append(Path(str(config.hydra.sweep.dir)) / "multirun.yaml")
        for path in paths:
            if not path.is_file():
                continue
            text = path.read_text(encoding="utf-8")
            clean = redact_text(text, replacement="REDACTED")  # a plain YAML scalar in any position
            if clean != text:
                atomic_write_text(path, clean)
