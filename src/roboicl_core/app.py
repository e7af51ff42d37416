"""What each command does once Hydra has composed the configuration."""

from __future__ import annotations

import contextlib
import errno
import logging
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

from omegaconf import DictConfig, OmegaConf

from . import plugins
from .settings import ConfigError, RunSettings, resolve

log = logging.getLogger("roboicl")


class UserError(SystemExit):
    """Exit with a one-line message (no traceback) for mistakes the user can fix."""

    def __init__(self, message: str) -> None:
        print(f"roboicl: error: {message}", file=sys.stderr)
        super().__init__(2)


#: Exit status of a run that stopped incomplete and resumable (``budget.run_max_cost_usd``, a lost worker).
BUDGET_EXIT = 3


class BudgetStop(SystemExit):
    """Exit with status 3 and one line saying how to continue: the run is incomplete, not broken."""

    def __init__(self, message: str) -> None:
        print(f"roboicl: {message}", file=sys.stderr)
        super().__init__(BUDGET_EXIT)


def check_before_start(settings: RunSettings) -> None:
    """Everything that can be refused from the config alone, before a simulator or model starts."""
    from .evaluate import make_selector
    from .requests import check_memory_budget

    selector = make_selector(settings)
    for task in settings.tasks:
        terminal = settings.shots if task.terminal_fallback or settings.window_method == "terminal_fallback" else 0
        step_limit = settings.step_limit_for(task)
        horizon = int(settings.episode_for(task).horizon)
        if settings.shots and not settings.blocks_auto and settings.blocks_per_demo * horizon > task.step_limit:
            raise ConfigError(
                f"blocks_per_demo={settings.blocks_per_demo} windows of horizon={horizon} need "
                f"{settings.blocks_per_demo * horizon} demonstration steps, but {task.name}'s demonstrations "
                f"end by its step limit of {task.step_limit}; lower blocks_per_demo or horizon "
                f"(blocks_per_demo=auto takes what each demonstration holds)."
            )
        check_memory_budget(
            selector, name=settings.memory, shots=settings.shots, blocks_per_demo=settings.blocks_per_demo,
            slots=settings.episode.slots, image_cap=settings.episode.image_cap, terminal_observations=terminal,
            nominal_chunks=-(-step_limit // horizon),  # an unbounded selector: one shown interaction per chunk
        )


def run_command(cfg: DictConfig) -> float | None:
    from .artifacts import atomic_write_text
    from .evaluate import make_gate, make_model
    from .secrets import config_secrets, register_secrets, scrub

    data = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a DictConfig gives a dict
    register_secrets(config_secrets(data))  # a literal model.api_key never reaches a file or log
    try:
        settings = resolve(data, plugins.registry())
        check_before_start(settings)
        model = make_model(settings) if settings.command == "run" else None
        gate = make_gate(settings) if settings.command == "run" else None
    except (ConfigError, LookupError, ValueError) as exc:
        raise UserError(str(exc)) from None
    run_dir = Path(settings.run_dir)
    config_text = OmegaConf.to_yaml(OmegaConf.create(scrub(data)))
    with _user_errors(settings.run_dir):
        if settings.command == "run":
            # config.yaml is written under the run directory's lock, once the directory is known to
            # belong to these settings, so a refused second run never overwrites it.
            try:
                return _run(settings, model, gate, lambda: atomic_write_text(run_dir / "config.yaml", config_text))
            except BaseException as exc:  # a crash, an interrupt or a stop: trackers close the run with it
                from .contracts import RunContext

                plugins.hook().roboicl_run_stopped(context=RunContext(str(run_dir), settings, [], {}), error=exc)
                raise
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / "config.yaml", config_text)
        if settings.command == "record":
            _record(settings)
            return None
        _export(settings)
        return None


#: OS errors a user's environment causes (full disk, read-only or forbidden directory, quota).
_ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT}


@contextlib.contextmanager
def _user_errors(run_dir: Any) -> Iterator[None]:
    """Store, demonstration and disk problems end the run with one line naming the fix."""
    from .artifacts import RunDirectoryError
    from .demo_import import DemoImportError
    from .demo_store import DemoIntegrityError, DemoStoreError
    from .demos import DemonstrationError
    from .export import ExportError
    from .options import OptionError
    from .requests import ImageBudgetError
    from .secrets import redact_text
    from .windows import WindowSelectionError

    try:
        yield
    except (DemoStoreError, DemoIntegrityError, DemonstrationError, WindowSelectionError, ImageBudgetError,
            RunDirectoryError, ExportError, DemoImportError, OptionError) as exc:  # OptionError: a plugin refused a value
        raise UserError(redact_text(str(exc))) from None
    except OSError as exc:
        if exc.errno not in _ENVIRONMENT_ERRNOS:
            raise
        where = f" at {exc.filename}" if exc.filename else ""
        raise UserError(
            f"cannot write{where}: {exc.strerror}; free space or choose a writable place (hydra.run.dir=... "
            f"for the run, ROBOICL_DEMO_STORE for demonstrations) and rerun: finished episodes are kept "
            f"(run directory: {run_dir})."
        ) from None


def _run(settings: RunSettings, model: Any, gate: Any, locked: Any = None) -> float | None:
    from .budget import RunBudgetReached
    from .contracts import ModelUnavailableError
    from .evaluate import run_suite
    from .parallel import WorkerLost
    from .report import console_summary, write_reports

    try:
        # Workers build their own model and gate from the settings (these ones checked the keys).
        parallel = settings.concurrency > 1
        rows = run_suite(settings, model=None if parallel else model, gate=None if parallel else gate,
                         locked=locked)
    except ModelUnavailableError as exc:
        from .secrets import redact_text

        raise UserError(f"the run stopped: {redact_text(str(exc))} (run directory: {settings.run_dir})") from None
    except RunBudgetReached as stop:
        write_reports(settings.run_dir)
        if stop.rows:
            print(console_summary(stop.rows))
        raise BudgetStop(stop.line()) from None
    except WorkerLost as lost:
        from .report import load_results

        if load_results(settings.run_dir):
            write_reports(settings.run_dir)
        raise BudgetStop(str(lost)) from None
    summary = write_reports(settings.run_dir)
    from .contracts import RunContext

    plugins.hook().roboicl_run_end(context=RunContext(str(settings.run_dir), settings, rows, summary))
    print(console_summary(rows))
    print(f"run directory: {Path(settings.run_dir).resolve()}")
    overall: float | None = summary["overall"]
    return overall


def _record(settings: RunSettings) -> None:
    from .demo_store import DemoStore, ensure_demonstrations

    store = DemoStore(settings.demo_store)
    factory = plugins.registry().get("embodiment", settings.embodiment)
    for task in settings.tasks:
        if settings.repair:
            kept, dropped = store.repair(task.embodiment, task.name)
            print(f"{task.embodiment}/{task.name}: repaired {store.path(task.embodiment, task.name)}: kept "
                  f"{len(kept)} demonstrations, dropped {', '.join(dropped) or 'none'}")
        have = store.count(task.embodiment, task.name)
        ensure_demonstrations(store, lambda: factory(**settings.embodiment_options), task,
                              have + settings.episodes if settings.append else settings.episodes,
                              seed=settings.seed, step_limit=settings.step_limit_for(task))
        print(f"{task.embodiment}/{task.name}: {store.count(task.embodiment, task.name)} demonstrations "
              f"in {store.path(task.embodiment, task.name)}")
    return None


def _export(settings: RunSettings) -> None:
    from .demo_store import DemoStore
    from .export import check_target, export_lerobot, export_robomimic

    opts, store = settings.export, DemoStore(settings.demo_store)
    fmt, given = opts["format"], opts.get("out")
    suffix = ".hdf5" if fmt == "robomimic" else ""
    outs = {}
    for task in settings.tasks:  # every output is checked before anything is read or written
        out = f"exports/{task.embodiment}/{task.name}-{fmt}{suffix}" if given is None else str(given)
        if len(settings.tasks) > 1 and given is not None and str(given).strip():
            out = str(Path(given) / f"{task.name}{suffix}")
        outs[task.name] = check_target(out, fmt, bool(opts.get("overwrite")))
    embodiment = plugins.registry().get("embodiment", settings.embodiment)(**settings.embodiment_options)
    try:
        for task in settings.tasks:
            spec = embodiment.spec.for_task(task)
            trajectories = store.load(task.embodiment, task.name, spec, opts.get("episodes"))
            if fmt == "robomimic":
                path = export_robomimic(trajectories, spec, outs[task.name], env_type=int(opts.get("env_type", 1)),
                                        overwrite=bool(opts.get("overwrite")),
                                        require_sim_states=hasattr(embodiment, "sim_state"))
            else:
                path = export_lerobot(trajectories, spec, outs[task.name], instruction=task.instruction,
                                      overwrite=bool(opts.get("overwrite")))
            print(f"{task.embodiment}/{task.name}: {len(trajectories)} demonstrations -> {path.resolve()}")
    finally:
        embodiment.close()


def run_tool(command: str, args: list[str]) -> int:
    if not args or args[0].startswith("-"):
        print(f"usage: python -m roboicl_core {command} RUN_DIR", file=sys.stderr)
        return 2
    run_dir = Path(args[0])
    from .sweep import is_sweep

    if is_sweep(run_dir):
        from .report import write_reports
        from .sweep import comparison_markdown, write_comparison

        for results in sorted(run_dir.glob("*/results.jsonl")):
            write_reports(results.parent)
        print(comparison_markdown(write_comparison(run_dir)), end="")
        print(f"wrote {run_dir / 'comparison.md'}")
        return 0
    if not (run_dir / "results.jsonl").exists():
        print(f"roboicl: error: {run_dir} holds no results.jsonl; pass a run directory "
              f"(runs/... or multirun/.../N).", file=sys.stderr)
        return 2
    from .report import console_summary, load_results, write_reports

    write_reports(run_dir)
    print(console_summary(load_results(run_dir)))
    print(f"wrote {run_dir / 'summary.md'}")
    return 0
