"""Experiment tracking: ``tracking.mlflow=true`` logs to MLflow, ``tracking.wandb=true`` to W&B.

MLflow (this module): one MLflow run stands for one RoboICL run directory (its id is kept in
``<run_dir>/mlflow_run_id``, so a resumed run keeps logging into the same MLflow run); it is made
when the first episode starts, with the run's params (embodiment, tasks, layouts, seed, the model
as the results name it, memory, shots, gate). Each episode is a nested run: the
results row's settings as params and its numbers as metrics, one point per model call with the
call's index as step (``call/score``, ``call/tokens_in``, ``call/tokens_cached``,
``call/cache_hit_rate``, ``call/latency_s``, ...), and its ``video.mp4`` and ``viewer.html`` (when
written) as artifacts; the parent gets each episode's numbers as ``episode/...`` at the episode's
ordinal step. When the suite ends the parent gets the summary (Overall, per-task means, calls,
tokens, cost), the resolved ``blocks_per_demo`` / ``memory_slots`` / ``horizon`` / ``plan_rows`` /
``window_method`` from the results rows (never the requested settings), and ``summary.md``,
``results.csv``, ``config.yaml`` and the plots as artifacts, and ends ``FINISHED``. A run that
stops early ends ``FAILED`` with the error in the tag ``roboicl.error`` (and so does its open
episode's run), or ``KILLED`` on an interrupt (Ctrl-C, SIGTERM) or a budget stop.

``tracking.uri`` names the tracking server or store (``null``: ``$MLFLOW_TRACKING_URI``, else
``sqlite:///mlflow.db`` in the directory the command was started from, as MLflow 3 itself
defaults; ``mlflow ui --backend-store-uri sqlite:///mlflow.db`` shows it). A plain path ending in
``.db`` is a SQLite store; another plain path or ``file:`` URI is MLflow's directory store, which
MLflow 3 keeps in maintenance mode (this plugin sets ``MLFLOW_ALLOW_FILE_STORE=true`` for it).
The plugin does nothing unless ``tracking.mlflow`` is true, and imports MLflow only then.

W&B: ``wandb_log`` (same params, per-call metrics, summary and files), imported only when
``tracking.wandb`` is true.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

from roboicl_core import hookimpl
from roboicl_core.results import METRIC_COLUMNS, PARAM_COLUMNS

from .calls import EPISODE_FILES, episode_calls, number, run_params

RUN_ID_FILE = "mlflow_run_id"
#: The run directory's reports each tracker stores with the run.
REPORT_FILES = ("summary.md", "results.csv", "config.yaml", "scores.png", "calls.png")
ERROR_TAG = "roboicl.error"
#: MLflow refuses a tag value over 8000 characters.
TAG_LIMIT = 5000

#: Runs this process has open, by resolved run directory: settings, MLflow parent and open episode.
_OPEN: dict[str, dict[str, Any]] = {}
_HANDLERS: list[bool] = []


def _tracking(context: Any) -> dict[str, Any]:
    return dict(getattr(getattr(context, "settings", None), "tracking", None) or {})


def _run_metrics(summary: dict[str, Any]) -> dict[str, float]:
    metrics = {"overall": summary.get("overall"), "episodes": summary.get("episodes")}
    for task, values in (summary.get("tasks") or {}).items():
        metrics[f"{task}.mean_score"] = values.get("mean_score")
        metrics[f"{task}.success_rate"] = values.get("success_rate")
    for key, value in (summary.get("resources") or {}).items():
        metrics[key] = value
    return {k: v for k, raw in metrics.items() if (v := number(raw)) is not None}


def tracking_uri(options: dict[str, Any]) -> str:
    """The MLflow tracking URI of ``tracking.uri`` (see the module docstring for the default)."""
    uri = options.get("uri") or os.environ.get("MLFLOW_TRACKING_URI")
    if not uri:
        launch = Path(os.environ.get("ROBOICL_LAUNCH_DIR") or os.getcwd())  # one store for a multirun's jobs
        return f"sqlite:///{(launch / 'mlflow.db').resolve()}"
    uri = str(uri)
    if "://" not in uri and uri.endswith(".db"):
        return f"sqlite:///{Path(uri).expanduser().resolve()}"
    if "://" not in uri or uri.startswith("file:"):
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        if "://" not in uri:
            uri = Path(uri).expanduser().resolve().as_uri()
    return uri


def _client(options: dict[str, Any]) -> Any:
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=tracking_uri(options))


def _parent(client: Any, options: dict[str, Any], run_dir: Path) -> str:
    """The MLflow run of ``run_dir``: the one it already has (reopened), or a new one in the experiment."""
    id_file = run_dir / RUN_ID_FILE
    if id_file.exists():
        run_id = id_file.read_text().strip()
        if client.get_run(run_id).info.status != "RUNNING":  # a resumed run is running again
            client.update_run(run_id, status="RUNNING")
        return run_id
    name = str(options.get("experiment") or "roboicl")
    experiment = client.get_experiment_by_name(name)
    experiment_id = experiment.experiment_id if experiment else client.create_experiment(name)
    run = client.create_run(experiment_id, run_name=run_dir.resolve().name,
                            tags={"roboicl.run_dir": str(run_dir.resolve())})
    run_dir.mkdir(parents=True, exist_ok=True)
    id_file.write_text(run.info.run_id)
    return str(run.info.run_id)


def _log_params(client: Any, run_id: str, params: dict[str, Any]) -> None:
    from mlflow.entities import Param

    logged = client.get_run(run_id).data.params  # MLflow refuses a param twice (a resumed run logs again)
    fresh = [Param(k, str(v)) for k, v in params.items() if k not in logged]
    if fresh:
        client.log_batch(run_id, params=fresh)


def _in_worker(settings: Any) -> bool:
    """Whether episode observers may run in a worker process (which must not open the run itself)."""
    return int(getattr(settings, "concurrency", 1) or 1) > 1 or getattr(settings, "executor", "local") == "ray"


def _state(context: Any) -> dict[str, Any] | None:
    """This process's record of the context's run, opened (and the MLflow parent made) on first use."""
    tracking = _tracking(context)
    if not (tracking.get("mlflow") or tracking.get("wandb")):
        return None
    run_dir = Path(context.run_dir)
    key = str(run_dir.resolve())
    if key not in _OPEN:
        state: dict[str, Any] = {"settings": context.settings, "run_dir": run_dir, "tracking": tracking,
                                 "parent": None, "episode": None, "ordinal": 0}
        if tracking.get("mlflow"):
            client = _client(tracking)
            state["parent"] = _parent(client, tracking, run_dir)
            _log_params(client, state["parent"], run_params(context.settings))
        _OPEN[key] = state
        _install_handlers()
    return _OPEN[key]


def _install_handlers() -> None:
    """On SIGTERM and at an exit that skipped the hooks, close the open runs (KILLED / FAILED)."""
    if _HANDLERS:
        return
    _HANDLERS.append(True)
    atexit.register(_close_all, "FAILED", "the process ended before the run finished", 1)
    if threading.current_thread() is not threading.main_thread():
        return
    previous = signal.getsignal(signal.SIGTERM)

    def on_sigterm(signum: int, frame: Any) -> None:
        _close_all("KILLED", "stopped by SIGTERM", 128 + signum)
        # Then the signal does what it did before: the process ends by it, as without tracking.
        signal.signal(signal.SIGTERM, previous if previous is not None else signal.SIG_DFL)
        if callable(previous):
            previous(signum, frame)
        else:
            os.kill(os.getpid(), signum)

    signal.signal(signal.SIGTERM, on_sigterm)


def _close_all(status: str, error: str, exit_code: int) -> None:
    for key in list(_OPEN):
        _close(_OPEN.pop(key), status, error, exit_code)


def _close(state: dict[str, Any], status: str, error: str | None, exit_code: int) -> None:
    """End the state's runs with ``status`` (``error`` as the tag), each tracker's failure kept to itself."""
    tracking = state["tracking"]
    if tracking.get("wandb"):
        try:
            from .wandb_log import finish

            finish(state["run_dir"], exit_code, error)
        except Exception as exc:  # a tracker's failure must not hide the run's own error
            print(f"roboicl: W&B could not record the run's end: {exc}", flush=True)
    if not (tracking.get("mlflow") and state.get("parent")):
        return
    try:
        client = _client(tracking)
        tags = {ERROR_TAG: error[-TAG_LIMIT:]} if error else {}
        runs = [r for r in (state.get("episode"), state["parent"]) if r]
        for run_id in runs:
            for k, v in tags.items():
                client.set_tag(run_id, k, v)
        if state.get("episode"):
            _log_calls(client, state["episode"], state["run_dir"], state.get("episode_key"))
        for run_id in runs:
            client.set_terminated(run_id, status)
    except Exception as exc:
        print(f"roboicl: MLflow could not record the run's end: {exc}", flush=True)


def _describe(error: BaseException) -> tuple[str, str, int]:
    """MLflow status, error text and exit code for the exception that stopped a run."""
    if isinstance(error, KeyboardInterrupt):
        return "KILLED", "interrupted (KeyboardInterrupt)", 130
    if isinstance(error, SystemExit):
        code = error.code if isinstance(error.code, int) else (0 if error.code is None else 1)
        cause = error.__cause__ or error.__context__  # a UserError keeps the error it explains
        text = f"{type(cause).__name__}: {cause}" if cause else f"exit status {code}"
        if code == 0:
            return "FINISHED", "", 0
        from roboicl_core.app import BUDGET_EXIT

        return ("KILLED" if code == BUDGET_EXIT else "FAILED"), text, code
    return "FAILED", f"{type(error).__name__}: {error}", 1


def _log_calls(client: Any, run_id: str, run_dir: Path, key: str | None) -> None:
    from mlflow.entities import Metric

    if not key:
        return
    now = int(time.time() * 1000)
    metrics = [Metric(f"call/{name}", value, now, int(call["call"]))
               for call in episode_calls(run_dir / "episodes" / key) for name, value in call.items() if name != "call"]
    for start in range(0, len(metrics), 1000):  # MLflow takes at most 1000 metrics per batch
        client.log_batch(run_id, metrics=metrics[start:start + 1000])


@hookimpl
def roboicl_episode_start(context: Any) -> None:
    if _in_worker(context.settings):
        return
    state = _state(context)
    if state is None:
        return
    state["episode_key"] = context.key
    if state["tracking"].get("wandb"):
        from .wandb_log import open_run

        open_run(state["tracking"], state["run_dir"], run_params(context.settings))
    if state.get("parent"):
        client = _client(state["tracking"])
        experiment_id = client.get_run(state["parent"]).info.experiment_id
        child = client.create_run(experiment_id, run_name=str(context.key),
                                  tags={"mlflow.parentRunId": state["parent"], "roboicl.episode": str(context.key)})
        state["episode"] = child.info.run_id


@hookimpl
def roboicl_episode_end(context: Any, result: Any) -> None:
    state = _state(context)
    if state is None:
        return
    state["ordinal"] += 1
    values = {k: v for k in METRIC_COLUMNS if (v := number(result.get(k))) is not None}
    run_dir, key = Path(context.run_dir), str(result.get("key"))
    calls = episode_calls(run_dir / "episodes" / key)
    if state["tracking"].get("wandb"):
        from .wandb_log import log_episode

        log_episode(state["tracking"], run_dir, run_params(context.settings), values, calls)
    if not state.get("parent"):
        return
    from mlflow.entities import Metric, Param

    client = _client(state["tracking"])
    parent = state["parent"]
    child = state.get("episode") if state.get("episode_key") == key else None
    if child is None:  # the episode ran in a worker process
        experiment_id = client.get_run(parent).info.experiment_id
        child = client.create_run(experiment_id, run_name=key,
                                  tags={"mlflow.parentRunId": parent, "roboicl.episode": key}).info.run_id
    now = int(time.time() * 1000)
    client.log_batch(child, metrics=[Metric(k, v, now, 0) for k, v in values.items()],
                     params=[Param(k, str(result.get(k))) for k in PARAM_COLUMNS if k in result])
    _log_calls(client, child, run_dir, key)
    for name in EPISODE_FILES:
        if (run_dir / "episodes" / key / name).exists():
            client.log_artifact(child, str(run_dir / "episodes" / key / name))
    client.set_terminated(child, "FINISHED")
    state["episode"] = None
    client.log_batch(parent, metrics=[Metric(f"episode/{k}", v, now, state["ordinal"]) for k, v in values.items()])


@hookimpl
def roboicl_run_end(context: Any) -> None:
    state = _state(context)
    if state is None:
        return
    metrics = _run_metrics(dict(context.summary or {}))
    rows = list(context.rows or [])
    params = run_params(context.settings, rows)
    run_dir = Path(context.run_dir)
    _OPEN.pop(str(run_dir.resolve()), None)
    if state["tracking"].get("wandb"):
        from .wandb_log import log_run

        log_run(state["tracking"], run_dir, params, metrics, rows, REPORT_FILES)
    if not state.get("parent"):
        return
    from mlflow.entities import Metric

    client = _client(state["tracking"])
    parent = state["parent"]
    now = int(time.time() * 1000)
    _log_params(client, parent, params)
    client.log_batch(parent, metrics=[Metric(k, v, now, 0) for k, v in metrics.items()])
    for name in REPORT_FILES:
        if (run_dir / name).exists():
            client.log_artifact(parent, str(run_dir / name))
    client.set_terminated(parent, "FINISHED")


@hookimpl
def roboicl_run_stopped(context: Any, error: BaseException) -> None:
    state = _OPEN.pop(str(Path(context.run_dir).resolve()), None)
    if state is None:  # no episode started: nothing was opened
        return
    status, text, code = _describe(error)
    _close(state, status, text, code)
