"""Command line: ``python -m roboicl_core [run|record|export|report|view|plugins] key=value ...``.

``run`` (the default) evaluates a model on tasks x layouts; ``record`` records scripted-expert
demonstrations; ``export`` writes the stored ones as LeRobot or robomimic data; ``report RUN_DIR``
rebuilds a run's summary; ``view RUN_DIR [--serve]`` writes (and serves) an HTML episode viewer;
``plugins`` lists what is loaded.
Everything else is Hydra: overrides, ``-m`` multiruns, ``--cfg job``, ``--info searchpath``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from . import plugins  # noqa: E402

SUBCOMMANDS = ("run", "record", "export", "report", "plugins", "view")


def print_plugins() -> int:
    infos = plugins.manager().info()
    for info in infos:
        origin = "built-in" if info.builtin else info.distribution
        print(f"{info.name}  {info.version}  ({origin})")
        print(f"    hooks: {', '.join(info.hooks) or '-'}")
        for kind, names in info.registers.items():
            print(f"    {kind}: {', '.join(names)}")
    return 0


def _declare_launcher_share() -> None:
    """A job of a joblib multirun shares the machine's cores with the launcher's other ``n_jobs`` (see cpus)."""
    from hydra.core.hydra_config import HydraConfig

    from .cpus import declare_share, machine_cpus

    try:
        n_jobs = HydraConfig.get().launcher.get("n_jobs")
    except (ValueError, AttributeError):  # no Hydra job (a test calling run_command), or no such launcher key
        return
    if isinstance(n_jobs, int) and n_jobs != 1:
        cpus = machine_cpus()
        declare_share(cpus / (n_jobs if n_jobs > 0 else max(1, cpus + 1 + n_jobs)))  # joblib: -1 is every core


@hydra.main(config_path="pkg://roboicl_conf", config_name="config", version_base="1.3")
def hydra_entry(cfg: DictConfig) -> float | None:
    from .app import run_command

    _declare_launcher_share()
    try:
        return run_command(cfg)
    except Exception:
        # A bug, not a user's mistake: show the traceback, but with registered secrets redacted and
        # without Hydra's "Error executing job with overrides: [...]" line, which echoes every
        # override, a literal model.api_key included.
        import traceback

        from .artifacts import redact_text

        print(redact_text(traceback.format_exc()), file=sys.stderr, end="")
        raise SystemExit(1) from None


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    command = args[0] if args and args[0] in SUBCOMMANDS else "run"
    if args and args[0] in SUBCOMMANDS:
        args = args[1:]
    if command == "plugins":
        return print_plugins()
    if command == "report":
        from .app import run_tool

        return run_tool(command, args)
    if command == "view":
        from . import viewer
        from .sweep import is_sweep, write_comparison

        if args and is_sweep(args[0]) and not args[1:]:
            write_comparison(args[0], pages=True)
            print(f"wrote {Path(args[0]) / 'comparison.html'}")
            return 0
        return viewer.main(args[0] if args else None, args[1:])
    # A literal key on the command line is a secret from the first line Hydra logs.
    from .artifacts import install_log_redaction, register_secrets

    register_secrets(a.split("=", 1)[1] for a in args
                     if a.lstrip("+~").split("=", 1)[0].endswith("api_key") and "=" in a)
    install_log_redaction()
    # Plugins are loaded before Hydra composes, so their config search paths are visible.
    plugins.manager()
    from hydra_plugins.roboicl_searchpath import register as register_searchpath

    register_searchpath()
    from .preflight import pin_for_workers, preflight

    args = pin_for_workers(args)
    # The sweep directory's root (roboicl_conf/config.yaml), resolved the same in jobs run elsewhere.
    os.environ.setdefault("ROBOICL_LAUNCH_DIR", os.getcwd())
    problem = preflight(command, args)
    if problem is not None:
        from .artifacts import redact_text

        print(f"roboicl: error: {redact_text(problem)}", file=sys.stderr)
        return 2
    sys.argv = [sys.argv[0], *([f"command={command}"] if command != "run" else []), *args]
    hydra_entry()
    return 0


if __name__ == "__main__":
    sys.exit(main())
