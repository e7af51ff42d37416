"""``tracking.wandb=true``: the run and its episodes in Weights & Biases (offline by default).

One W&B run stands for one RoboICL run directory: its id is kept in ``<run_dir>/wandb_run_id`` and
the run is resumed (``resume="allow"``) by a rerun, so ``wandb sync`` joins the pieces. It opens
when the first episode starts, with the run's params as its config. Every episode adds its
results row's numbers as ``episode/score``, ``episode/model_calls``, ... (x axis
``episode/index``) and one point per model call as ``call/score``, ``call/tokens_in``,
``call/tokens_cached``, ``call/cache_hit_rate``, ``call/latency_s``, ... (x axis ``call/index``,
the call's ordinal in the run; ``call/episode_call`` is its index within the episode). When the
suite ends the run gets the table ``episode_table`` (every episode's row), the summary
(``overall``, ``episodes``, per-task means, calls, tokens, cost) and ``summary.md``,
``results.csv``, the plots and the run's config as ``roboicl-config.yaml`` (W&B keeps its own
``config.yaml``) as files, then finishes with exit code 0. A run that stops early finishes with
the process's exit code (1 for an error, 130 for Ctrl-C, 143 for SIGTERM, 2 or 3 for a refused or
budget-stopped run) and the error in ``roboicl/error``.

``tracking.wandb_mode`` is W&B's mode: ``offline`` (the default, nothing leaves the machine;
``wandb sync DIR`` uploads later) or ``online`` (needs ``WANDB_API_KEY``); ``tracking.wandb_dir``
the folder W&B writes into (null: ``$WANDB_DIR`` or ``./wandb``); ``tracking.experiment`` is the
W&B project. The command line W&B records with the run has every known secret (a literal
``model.api_key``, a provider key) replaced by ``REDACTED``.
"""

from __future__ import annotations

import secrets
import shutil
import sys
from pathlib import Path
from typing import Any

from roboicl_core.results import TABLE_COLUMNS
from roboicl_core.secrets import redact_text

#: The open W&B run of each run directory this process is logging, and its call count.
_OPEN: dict[str, Any] = {}
_CALLS: dict[str, list[int]] = {}
RUN_ID_FILE = "wandb_run_id"
TABLE_KEY = "episode_table"
#: Our files under names W&B does not use for its own (it writes config.yaml, requirements.txt, ...).
FILE_NAMES = {"config.yaml": "roboicl-config.yaml"}


def open_run(options: dict[str, Any], run_dir: Path, params: dict[str, Any]) -> Any:
    key = str(run_dir.resolve())
    if key in _OPEN:
        return _OPEN[key]
    import wandb

    id_file = run_dir / RUN_ID_FILE
    run_id = id_file.read_text().strip() if id_file.exists() else secrets.token_hex(4)  # W&B ids: [a-z0-9]
    run_dir.mkdir(parents=True, exist_ok=True)
    id_file.write_text(run_id)
    directory = options.get("wandb_dir")
    if directory:
        Path(directory).mkdir(parents=True, exist_ok=True)
    # W&B records the process's command line (the run's ``args``, wandb-metadata.json once synced)
    # when the run starts, a literal model.api_key=... included; it reads sys.argv then (and again
    # only for a job artifact, which is turned off).
    argv = sys.argv
    sys.argv = [redact_text(a, replacement="REDACTED") for a in argv]
    try:
        run = wandb.init(project=str(options.get("experiment") or "roboicl"), id=run_id, resume="allow",
                         name=run_dir.resolve().name, mode=str(options.get("wandb_mode") or "offline"),
                         dir=str(directory) if directory else None, config=params, reinit="create_new",
                         settings=wandb.Settings(console="off", silent=True, disable_job_creation=True))
    finally:
        sys.argv = argv
    run.define_metric("episode/index")
    run.define_metric("episode/*", step_metric="episode/index")
    run.define_metric("call/index")
    run.define_metric("call/*", step_metric="call/index")
    _OPEN[key] = run
    _CALLS[key] = [0, 0]  # calls and episodes logged by this process
    return run


def log_episode(options: dict[str, Any], run_dir: Path, params: dict[str, Any], metrics: dict[str, float],
                calls: list[dict[str, float]]) -> None:
    run = open_run(options, run_dir, params)
    key = str(run_dir.resolve())
    count = _CALLS[key]
    for call in calls:
        count[0] += 1
        point = {f"call/{k}": v for k, v in call.items() if k != "call"}
        run.log({**point, "call/index": count[0], "call/episode_call": call["call"]})
    count[1] += 1
    run.log({**{f"episode/{k}": v for k, v in metrics.items()}, "episode/index": count[1]})


def log_run(options: dict[str, Any], run_dir: Path, params: dict[str, Any], metrics: dict[str, float],
            rows: list[dict[str, Any]], files: tuple[str, ...]) -> None:
    import wandb

    run = open_run(options, run_dir, params)
    run.config.update(params, allow_val_change=True)  # the resolved values the rows carry
    table = wandb.Table(columns=list(TABLE_COLUMNS))
    for row in rows:
        table.add_data(*[row.get(c) for c in TABLE_COLUMNS])
    run.log({TABLE_KEY: table})
    run.summary.update(metrics)
    for name in files:
        if (run_dir / name).exists():
            copy = Path(run.dir) / FILE_NAMES.get(name, name)
            shutil.copyfile(run_dir / name, copy)
            run.save(str(copy), base_path=str(run.dir), policy="now")
    finish(run_dir, 0, None)


def finish(run_dir: Path, exit_code: int, error: str | None) -> None:
    """Finish the run directory's open W&B run with ``exit_code`` (and the error that stopped it)."""
    key = str(Path(run_dir).resolve())
    run = _OPEN.pop(key, None)
    _CALLS.pop(key, None)
    if run is None:
        return
    if error:
        run.summary["roboicl/error"] = error
    run.finish(exit_code=exit_code)
