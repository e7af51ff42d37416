"""Hydra callbacks: gather a multirun's jobs into one comparison table when the sweep ends."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .artifacts import atomic_write_text
from .sweep import comparison_markdown, write_comparison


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

        from .secrets import config_secrets, redact_text, register_secrets

        data = cast(dict[str, Any], OmegaConf.to_container(config, resolve=False))  # a DictConfig gives a dict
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
