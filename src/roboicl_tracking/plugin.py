"""Experiment tracking: ``tracking.mlflow=true`` logs to MLflow, ``tracking.wandb=true`` to W&B.

MLflow (this module): every episode and the run's summary, config and reports.

One MLflow run stands for one RoboICL run directory (its id is kept in ``<run_dir>/mlflow_run_id``,
so a resumed run keeps logging into the same MLflow run); each episode is a nested run with the
episode's settings as params and its results row as metrics. When the suite ends the parent run
gets the summary (Overall, per-task means, calls, tokens, cost), the settings as params and
``summary.md``, ``results.csv``, ``config.yaml`` and the plots as artifacts.

``tracking.uri`` names the tracking server or store (``null``: ``$MLFLOW_TRACKING_URI``, else
``./mlruns``). MLflow keeps its plain-directory store in maintenance mode and refuses it unless
``MLFLOW_ALLOW_FILE_STORE=true``; this plugin sets that for ``file:`` and plain-path URIs only. The
plugin does nothing unless ``tracking.mlflow`` is true, and imports MLflow only then.

W&B: ``wandb_log`` (same summary and files; episodes as history steps and one table), imported
only when ``tracking.wandb`` is true.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from roboicl_core import hookimpl

#: Results-row fields logged as metrics of an episode's run.
EPISODE_METRICS = ("score", "success", "steps", "model_calls", "executed_chunks", "rejected_calls", "safety_holds",
                   "tokens_in", "tokens_cached", "tokens_out", "cache_hit_rate", "cost_usd", "api_seconds",
                   "wall_seconds")
#: Results-row fields logged as params of an episode's run.
EPISODE_PARAMS = ("task", "category", "layout", "seed", "shots", "blocks_per_demo", "memory_slots", "memory",
                  "gate", "model", "horizon", "ended_by", "key")
RUN_ID_FILE = "mlflow_run_id"
#: The run directory's reports each tracker stores with the run.
REPORT_FILES = ("summary.md", "results.csv", "config.yaml", "scores.png", "calls.png")


def _tracking(context: Any) -> dict[str, Any]:
    return dict(getattr(getattr(context, "settings", None), "tracking", None) or {})


def _run_params(settings: Any) -> dict[str, Any]:
    names = ("embodiment", "model", "memory", "shots", "blocks_per_demo", "memory_slots", "gate")
    return {k: v for k in names if (v := getattr(settings, k, None)) is not None}


def _run_metrics(summary: dict[str, Any]) -> dict[str, float]:
    metrics = {"overall": summary.get("overall"), "episodes": summary.get("episodes")}
    for task, values in (summary.get("tasks") or {}).items():
        metrics[f"{task}.mean_score"] = values.get("mean_score")
        metrics[f"{task}.success_rate"] = values.get("success_rate")
    for key, value in (summary.get("resources") or {}).items():
        metrics[key] = value
    return {k: v for k, raw in metrics.items() if (v := _number(raw)) is not None}


def _client(options: dict[str, Any]) -> Any:
    uri = options.get("uri") or os.environ.get("MLFLOW_TRACKING_URI") or "mlruns"
    if "://" not in uri or uri.startswith("file:"):
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        if "://" not in uri:
            uri = Path(uri).expanduser().resolve().as_uri()
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _parent(client: Any, options: dict[str, Any], run_dir: Path) -> str:
    """The MLflow run of ``run_dir``: the one it already has, or a new one in the experiment."""
    id_file = run_dir / RUN_ID_FILE
    if id_file.exists():
        return id_file.read_text().strip()
    name = str(options.get("experiment") or "roboicl")
    experiment = client.get_experiment_by_name(name)
    experiment_id = experiment.experiment_id if experiment else client.create_experiment(name)
    run = client.create_run(experiment_id, run_name=run_dir.resolve().name,
                            tags={"roboicl.run_dir": str(run_dir.resolve())})
    id_file.write_text(run.info.run_id)
    return run.info.run_id


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    return float(value) if isinstance(value, (int, float)) else None


@hookimpl
def roboicl_episode_end(context: Any, result: Any) -> None:
    tracking = _tracking(context)
    values = {k: v for k in EPISODE_METRICS if (v := _number(result.get(k))) is not None}
    if tracking.get("wandb"):
        from .wandb_log import log_episode

        log_episode(tracking, Path(context.run_dir), _run_params(context.settings), values)
    if not tracking.get("mlflow"):
        return
    client = _client(tracking)
    parent = _parent(client, tracking, Path(context.run_dir))
    experiment_id = client.get_run(parent).info.experiment_id
    child = client.create_run(experiment_id, run_name=str(result.get("key")),
                              tags={"mlflow.parentRunId": parent, "roboicl.episode": str(result.get("key"))})
    from mlflow.entities import Metric, Param

    now = int(__import__("time").time() * 1000)
    metrics = [Metric(k, v, now, 0) for k, v in values.items()]
    params = [Param(k, str(result.get(k))) for k in EPISODE_PARAMS if k in result]
    client.log_batch(child.info.run_id, metrics=metrics, params=params)
    client.set_terminated(child.info.run_id, "FINISHED")


@hookimpl
def roboicl_run_end(context: Any) -> None:
    tracking = _tracking(context)
    metrics = _run_metrics(context.summary or {})
    params = _run_params(context.settings)
    run_dir = Path(context.run_dir)
    if tracking.get("wandb"):
        from .wandb_log import log_run

        log_run(tracking, run_dir, params, metrics, list(context.rows or []), REPORT_FILES)
    if not tracking.get("mlflow"):
        return
    from mlflow.entities import Metric, Param

    client = _client(tracking)
    parent = _parent(client, tracking, run_dir)
    now = int(__import__("time").time() * 1000)
    logged = client.get_run(parent).data.params  # MLflow refuses a param twice (a resumed run logs again)
    client.log_batch(
        parent,
        metrics=[Metric(k, v, now, 0) for k, v in metrics.items()],
        params=[Param(k, str(v)) for k, v in params.items() if k not in logged],
    )
    for name in REPORT_FILES:
        if (run_dir / name).exists():
            client.log_artifact(parent, str(run_dir / name))
    client.set_terminated(parent, "FINISHED")
