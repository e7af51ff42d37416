"""Command line: ``python -m roboicl_core [run|record|export|report|view|plugins] key=value ...``.

``run`` (the default) evaluates a model on tasks x layouts; ``record`` records scripted-expert
demonstrations; ``export`` writes the stored ones as LeRobot or robomimic data; ``report RUN_DIR``
rebuilds a run's summary; ``view RUN_DIR [--serve]`` writes (and serves) an HTML episode viewer;
``plugins`` lists what is loaded.
Everything else is Hydra: overrides, ``-m`` multiruns, ``--cfg job``, ``--info searchpath``; what
Hydra prints itself (the config, an override it refuses) shows a literal ``...api_key=`` as ``REDACTED``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any, TextIO, cast

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
os.environ.setdefault("MUJOCO_GL", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from . import plugins  # noqa: E402

SUBCOMMANDS = ("run", "record", "export", "report", "plugins", "view")
#: A redacted secret in what Hydra prints: a plain YAML scalar, as in the ``.hydra/`` files it saves.
REDACTED_SCALAR = "REDACTED"


def print_plugins() -> int:
    infos = plugins.manager().info()
    for info in infos:
        origin = "built-in" if info.builtin else info.distribution
        print(f"{info.name}  {info.version}  ({origin})")
        print(f"    hooks: {', '.join(info.hooks) or '-'}")
        for kind, names in info.registers.items():
            print(f"    {kind}: {', '.join(names)}")
    return 0


def command_line_secrets(args: list[str]) -> list[str]:
    """The values of ``...api_key=`` overrides, as typed and as Hydra reads them (quotes gone, each of a sweep)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import ChoiceSweep

    parser = OverridesParser.create()
    found: list[str] = []
    for a in args:
        key, eq, typed = a.lstrip("+~").partition("=")
        if not (eq and key.endswith("api_key")):
            continue
        found.append(typed)
        try:
            value = parser.parse_override(a).value()
        except Exception:  # not an override Hydra can read: it reports that itself, and the typed text is kept
            continue
        found += [v for v in (value.list if isinstance(value, ChoiceSweep) else [value]) if isinstance(v, str)]
    return found


class _RedactedStream:
    """A console stream that writes each text with the known secrets replaced by ``REDACTED``."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        from .secrets import redact_text

        self._stream.write(redact_text(text, replacement=REDACTED_SCALAR))
        return len(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


@contextmanager
def redacted_console() -> Iterator[None]:
    """Redact what Hydra itself prints: the config (``--cfg``, ``--help``) and its override errors.

    Those go straight to ``sys.stdout`` / ``sys.stderr`` before any job runs, a literal
    ``model.api_key`` included; each is one write (``print`` of the whole YAML, one error text),
    so a secret is never split between two.
    """
    out, err = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = cast(TextIO, _RedactedStream(out)), cast(TextIO, _RedactedStream(err))
    try:
        yield
    finally:
        sys.stdout, sys.stderr = out, err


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

        from .secrets import redact_text

        print(redact_text(traceback.format_exc()), file=sys.stderr, end="")
        raise SystemExit(1) from None


def _load_config_plugins() -> None:
    """Plugins are loaded before Hydra composes, so their config search paths are visible."""
    plugins.manager()
    from hydra_plugins.roboicl_searchpath import register as register_searchpath

    register_searchpath()


def _completion(request: str) -> int:
    from .cli_help import complete

    _load_config_plugins()

    def hydra_query() -> None:
        sys.argv = [sys.argv[0], "-sc", request]
        hydra_entry()

    return complete(request, hydra_query)


def _help(command: str, args: list[str]) -> int:
    """``COMMAND --help``: the command's own page (its knobs as this command line composes them)."""
    from .cli_help import command_help

    overrides = [a for a in args if a not in ("-h", "--help")]
    if command in ("run", "record", "export"):
        from .preflight import preflight

        _load_config_plugins()
        problem = preflight(command, overrides)
        if problem is not None:
            from .secrets import redact_text

            print(f"roboicl: error: {redact_text(problem)}", file=sys.stderr)
            return 2
    from .secrets import redact_text, register_secrets

    register_secrets(command_line_secrets(overrides))  # the page shows model.api_key's value
    print(redact_text(command_help(command, overrides), replacement=REDACTED_SCALAR), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    from .cli_help import completion_request

    request = completion_request(args)
    if request is not None:
        return _completion(request)
    command = args[0] if args and args[0] in SUBCOMMANDS else "run"
    if args and args[0] in SUBCOMMANDS:
        args = args[1:]
        if any(a in ("-h", "--help") for a in args):
            return _help(command, args)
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
    from .secrets import install_log_redaction, register_secrets

    register_secrets(command_line_secrets(args))
    install_log_redaction()
    _load_config_plugins()
    from .preflight import HYDRA_FLAGS, pin_for_workers, preflight

    args = pin_for_workers(args)
    # The sweep directory's root (roboicl_conf/config.yaml), resolved the same in jobs run elsewhere.
    os.environ.setdefault("ROBOICL_LAUNCH_DIR", os.getcwd())
    problem = preflight(command, args)
    if problem is not None:
        from .secrets import redact_text

        print(f"roboicl: error: {redact_text(problem)}", file=sys.stderr)
        return 2
    sys.argv = [sys.argv[0], *([f"command={command}"] if command != "run" else []), *args]
    # With a flag Hydra may print instead of running, or fail before any job; without one, preflight
    # has composed the command line and the job's own output is left as it is.
    with redacted_console() if any(a.startswith(HYDRA_FLAGS) for a in args) else nullcontext():
        hydra_entry()
    return 0


if __name__ == "__main__":
    sys.exit(main())
