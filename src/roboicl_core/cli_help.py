"""What the command line tells a user about itself: each command's ``--help`` page and shell completion.

A command's page lists the knobs it reads with their current values (the config composed from the
same command line, so ``run model=litellm --help`` shows litellm's ``model.*``) and what each does
(the comment beside the key in its YAML file), an example, and where its output goes. Completion
wraps Hydra's (``-sc query=bash``): the command word is taken off the line Hydra parses, the first
word offers the commands, and ``task=`` offers only the selected embodiment's tasks.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .preflight import compose, group_options

PROG = "python -m roboicl_core"


@dataclass(frozen=True)
class Command:
    summary: str
    usage: str
    examples: tuple[str, ...]
    output: str
    keys: tuple[str, ...] | None = None
    """Top-level settings it reads (``None``: all but the other commands' own)."""
    groups: tuple[str, ...] = ()
    """Config groups whose option knobs (``group.*``) it reads."""


#: Settings only another command reads.
_NOT_RUN = ("command", "episodes", "export", "run_dir")
COMMANDS: dict[str, Command] = {
    "run": Command(
        "Evaluate a model on tasks x layouts (the default command).",
        f"{PROG} [run] [group=option ...] [key=value ...]   (-m for a multirun sweep)",
        (f"{PROG} embodiment=franka task=lift shots=1",
         f"{PROG} model=litellm model.name=openai/gpt-4.1-mini tasks=all layouts=3",
         f"{PROG} -m memory=anchored,first_recent shots=1"),
        "runs/<embodiment>-<model.name>/<the overrides>/ (hydra.run.dir=DIR picks another; rerunning the "
        "same command resumes it): results.json/.csv/.jsonl, summary.md, plots, config.yaml, and per "
        "episode episodes/<key>/ (every request and reply, receipts, the MP4). A -m sweep: "
        "multirun/<embodiment>-<model.name>/<overrides>/ per job and comparison.md/.json beside them.",
        groups=("embodiment", "model", "memory", "gate", "demos", "executor"),
    ),
    "record": Command(
        "Record scripted-expert demonstrations into the demonstration store.",
        f"{PROG} record [embodiment=... task=NAME|tasks=all] [episodes=N] [+append=true] [+repair=true]",
        (f"{PROG} record embodiment=bimanual task=build_tower episodes=3",
         f"{PROG} record task=lift episodes=2 +append=true"),
        "<demo_store>/<embodiment>/<task>.hdf5 (demo_store=DIR or $ROBOICL_DEMO_STORE picks another); "
        "the line printed per task names the file. +append=true records episodes=N more; +repair=true "
        "first keeps a damaged store's good demonstrations.",
        keys=("embodiment", "task", "tasks", "episodes", "seed", "demo_store"),
        groups=("embodiment",),
    ),
    "export": Command(
        "Write the stored demonstrations as a LeRobot v3.0 dataset or a robomimic HDF5 file.",
        f"{PROG} export [embodiment=... task=NAME|tasks=all] [export.format=lerobot|robomimic] [export.out=PATH]",
        (f"{PROG} export embodiment=franka task=lift export.format=robomimic",
         f"{PROG} export tasks=all export.out=exports/franka-all"),
        "exports/<embodiment>/<task>-<format> (a LeRobot folder) or ...-robomimic.hdf5; export.out=PATH "
        "picks the place (with several tasks, a folder holding one per task).",
        keys=("embodiment", "task", "tasks", "demo_store", "export"),
        groups=("embodiment",),
    ),
    "report": Command(
        "Rebuild a run's reports from its results.jsonl (or a sweep's comparison from its jobs).",
        f"{PROG} report RUN_DIR|SWEEP_DIR",
        (f"{PROG} report runs/franka-scripted/shots=1",
         f"{PROG} report multirun/franka-scripted"),
        "into RUN_DIR: summary.md, results.csv/.json and the plots, and the summary on the console; for a "
        "sweep directory (a multirun's, holding jobs N/): every job's reports and SWEEP_DIR/comparison.md/.json.",
        keys=(),
    ),
    "view": Command(
        "Write the HTML viewer of a run (episode pages), a page comparing two runs, or a sweep's page.",
        f"{PROG} view RUN_DIR [--serve] [--port N] [--force] [--rerun EPISODE]   or   "
        f"{PROG} view RUN_A RUN_B [--out FILE]   or   {PROG} view SWEEP_DIR",
        (f"{PROG} view runs/franka-scripted/shots=1 --serve",
         f"{PROG} view runs/franka-scripted/shots=0 runs/franka-scripted/shots=1",
         f"{PROG} view multirun/franka-scripted"),
        "RUN_DIR/viewer.html and episodes/<key>/viewer.html (per episode: calls filterable by outcome, gate "
        "and arm, the video seeking to a call's observation, commanded vs measured end-effector pose, joints, "
        "and latency, token and cost timelines per call; --serve serves them on 127.0.0.1 and rebuilds a page "
        "as its episode grows); with RUN_B, both viewers and RUN_A/compare.html (or --out FILE): the settings "
        "each run resolved, their summaries, and each episode both ran (same task, layout, seed) with overlaid "
        "score, end-effector, token and cost curves and both videos; for a sweep directory, each job's viewer "
        "and SWEEP_DIR/comparison.html (the sweep page: per-task charts of mean score and success rate per "
        "sweep point with 95 % intervals, Student t and Wilson, and one row per job, linked to its viewer).",
        keys=(),
    ),
    "plugins": Command(
        "List the loaded plugins: name, version, origin, hooks and what each registers.",
        f"{PROG} plugins",
        (f"{PROG} plugins",),
        "the console only.",
        keys=(),
    ),
}

#: Knobs set with a leading ``+`` (absent from the config), per command.
_ADDED = {"record": (("+append=true", "record episodes=N more demonstrations than those stored"),
                     ("+repair=true", "first keep a damaged store's good demonstrations"))}


def _config_files(group: str, option: str) -> Iterator[Path]:
    """The YAML files that may hold ``group/option`` (the core's config package, then plugins' paths)."""
    roots: list[Any] = [resources.files("roboicl_conf")]
    try:
        from .plugins import config_searchpaths

        for p in config_searchpaths():
            scheme, _, rest = p.partition("://")
            if scheme == "pkg":
                with contextlib.suppress(ModuleNotFoundError):
                    roots.append(resources.files(rest.replace("/", ".")))
            elif scheme == "file":
                roots.append(Path(rest))
    except Exception:  # a broken plugin: its comments are missing from the page, nothing else
        pass
    name = "config.yaml" if not group else f"{group}/{option}.yaml"
    for root in roots:
        path = Path(str(root)) / name
        if path.is_file():
            yield path


def yaml_comments(text: str) -> dict[str, str]:
    """``dotted.key -> comment`` of a YAML file: the comment beside a key (and its continuation lines),
    else the first line of the comment block right above it."""
    found: dict[str, str] = {}
    parents: list[tuple[int, str]] = []
    above: list[str] = []
    last: str | None = None
    for line in text.splitlines():
        key = re.match(r"^(\s*)([A-Za-z_]\w*):(?:\s+([^#]*?))?\s*(?:#\s?(.*))?$", line)
        comment = re.match(r"^(\s*)#\s?(.*)$", line)
        if key:
            indent = len(key.group(1))
            parents = [(i, k) for i, k in parents if i < indent]
            dotted = ".".join([k for _, k in parents] + [key.group(2)])
            note = (key.group(4) or "").strip()
            if not note and above:
                note = re.sub(rf"^{key.group(2)}:\s*", "", above[0])
            if note:
                found[dotted] = note
            parents.append((indent, key.group(2)))
            last, above = (dotted if key.group(4) else None), []
        elif comment and last and len(comment.group(1)) > 8:  # a continuation aligned under a key's comment
            found[last] += " " + comment.group(2).strip()
        elif comment:
            above.append(comment.group(2).strip())
            last = None
        else:
            above, last = [], None
    return found


def _comments(group: str, option: str) -> dict[str, str]:
    """The line documenting each knob of ``group/option``: its YAML file's comments, if a plugin ships
    one, else the ``Options:`` section of the registered factory's docstring (``config_nodes``)."""
    for path in _config_files(group, option):
        return yaml_comments(path.read_text())
    from . import plugins
    from .config_nodes import parameter_docs

    kind = plugins.kind_of(group)
    table = plugins.registry().entries.get(kind, {})
    return parameter_docs(table[option].obj) if option in table else {}


def _shown(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def _leaf(cfg: Any, key: str) -> str:
    from omegaconf import OmegaConf

    try:
        return _shown(OmegaConf.select(cfg, key, throw_on_resolution_failure=True))
    except Exception:  # ${hydra:...} and the like have no value outside a job: show the expression
        node = OmegaConf.to_container(cfg, resolve=False)
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return _shown(node)


def _knob_lines(cfg: Any, prefix: str, keys: list[str], comments: Mapping[str, str], strip: str = "") -> list[str]:
    lines = []
    for key in keys:
        setting = f"{prefix}{key}={_leaf(cfg, (strip + '.' if strip else '') + key)}"
        note = comments.get(key, "")
        if len(setting) >= 34 and note:
            lines += [f"  {setting}", f"  {'':<34} {note}"]
        else:
            lines.append(f"  {setting:<34} {note}".rstrip())
    return lines


def command_help(command: str, overrides: list[str]) -> str:
    """The ``COMMAND --help`` page, its knobs read from the config these overrides compose."""
    spec = COMMANDS[command]
    lines = [f"usage: {spec.usage}", "", spec.summary, ""]
    if spec.keys != ():
        from omegaconf import OmegaConf

        cfg = compose([o for o in overrides if not o.startswith("-")])
        top = yaml_comments(next(_config_files("", "")).read_text())
        keys = spec.keys if spec.keys is not None else tuple(k for k in cfg if k not in _NOT_RUN)
        groups = [k for k in keys if OmegaConf.is_dict(cfg.get(k)) and k in spec.groups]
        lines.append("groups (group=option; the current one first):")
        for g in [*spec.groups, *(("task",) if "tasks" in keys else ())]:
            options = _task_names(cfg) if g == "task" else group_options(g)
            current = cfg[g].get("name") if g != "task" and OmegaConf.is_dict(cfg.get(g)) else None
            ordered = [o for o in options if o == current] + [o for o in options if o != current]
            lines.append(f"  {g}={'|'.join(ordered)}")
        lines += ["", "knobs (key=current value, then what it does):"]
        plain = [k for k in keys if k not in groups and k != "task" and not OmegaConf.is_dict(cfg.get(k))]
        lines += _knob_lines(cfg, "", plain, top)
        for added, note in _ADDED.get(command, ()):
            lines.append(f"  {added:<34} {note}")
        for k in keys:
            if OmegaConf.is_dict(cfg.get(k)) and k not in spec.groups:
                lines += ["", f"{k}.* :"]
                sub = {n.partition(".")[2]: c for n, c in top.items() if n.startswith(k + ".")}
                lines += _knob_lines(cfg, f"{k}.", list(cfg[k]), sub, strip=k)
        for g in groups:
            name = cfg[g].get("name")
            knobs = [o for o in cfg[g] if o not in ("name", "backend")]
            if g == "model" and "backend" in cfg[g]:
                knobs.insert(0, "name")  # the model string the backend serves, not the plugin
            if knobs:
                lines += ["", f"{g}.* ({g}={cfg[g].get('backend') or name}; another {g}=... has its own):"]
                lines += _knob_lines(cfg, f"{g}.", knobs, _comments(g, str(cfg[g].get("backend") or name)), strip=g)
    if command == "view":
        lines += ["options:", *_viewer_options()]
    lines += ["", "examples:", *(f"  {e}" for e in spec.examples), "", "output:", f"  {spec.output}"]
    if command in ("run", "record", "export"):
        lines += ["", f"Every knob is key=value (a new key needs +key=value); `{PROG} {command} --cfg job` "
                  "prints the composed config; -sc install=bash installs shell completion."]
    return "\n".join(lines) + "\n"


def _viewer_options() -> list[str]:
    """The viewer's own flags, as its argument parser describes them."""
    from . import viewer

    parser: Callable[[], Any] | None = getattr(viewer, "_parser", None)
    if parser is None:
        return []
    text = parser().format_help()
    _, _, options = text.partition("options:\n")
    return [line for line in options.splitlines() if line.strip() and "show this help" not in line]


def _task_names(cfg: Any) -> list[str]:
    """The tasks of the config's embodiment, as the registry knows them."""
    from . import plugins

    emb = cfg.embodiment.get("name") if cfg.get("embodiment") is not None else None
    return sorted(t.name for t in plugins.registry().tasks_for(str(emb)))


# --------------------------------------------------------------------------------------------------
# Shell completion
# --------------------------------------------------------------------------------------------------

#: ``-sc install=bash``: completion for ``roboicl ...`` and ``python -m roboicl_core ...`` (Hydra's
#: own script finds the program as ``python FILE.py`` only). The word bash replaces is split at
#: COMP_WORDBREAKS (``=`` and ``:`` among them), so what precedes it is cut off each candidate.
BASH_SCRIPT = r"""_roboicl_complete()
{
    local line="${COMP_LINE:0:COMP_POINT}" helper
    local words=($line)
    if [[ "${words[0]##*/}" == roboicl ]]; then
        helper="${words[0]}"
    elif [[ "${words[0]##*/}" == python* && "${words[1]}" == -m && "${words[2]}" == roboicl_core ]]; then
        helper="${words[0]} -m roboicl_core"
    else
        return 1
    fi
    local cur="${line##*[[:space:]]}"
    local choices
    choices=$(COMP_POINT=${#line} COMP_LINE="$line" $helper -sc query=bash 2>/dev/null)
    COMPREPLY=($(compgen -W "$choices" -- "$cur"))
    local word="${COMP_WORDS[COMP_CWORD]}"
    if [[ -n "$cur" && "$word" != "$cur" && "$cur" == *"$word" ]]; then
        local drop="${cur%"$word"}"
        COMPREPLY=("${COMPREPLY[@]#"$drop"}")
    fi
    if [[ ${#COMPREPLY[@]} -eq 1 && "${COMPREPLY[0]}" == *[=.] ]]; then
        compopt -o nospace 2>/dev/null
    fi
}
complete -o default -F _roboicl_complete roboicl python python3
"""
BASH_UNINSTALL = "complete -r roboicl python python3 2>/dev/null; unset -f _roboicl_complete\n"

_PROGRAM = re.compile(r"^\s*(?:\S*python[\d.]*\s+-m\s+roboicl_core|\S*roboicl)(?=\s|$)\s?")


def completion_request(args: list[str]) -> str | None:
    """``install=bash``, ``query=bash``... when the command line asks for shell completion."""
    for flag in ("-sc", "--shell-completion"):
        if flag in args and args.index(flag) + 1 < len(args):
            return args[args.index(flag) + 1]
    return None


def complete(request: str, hydra_query: Callable[[], None]) -> int:
    """Answer ``-sc REQUEST``: our bash script, or Hydra's candidates for the line after the command word."""
    action, _, shell = request.partition("=")
    if action in ("install", "uninstall") and shell in ("bash", "zsh"):
        print(BASH_SCRIPT if action == "install" else BASH_UNINSTALL, end="")
        return 0
    if action != "query":
        hydra_query()
        return 0
    line = os.environ.get("COMP_LINE", "")
    rest = _PROGRAM.sub("", line, count=1)
    words, new_word = rest.split(), rest == "" or rest[-1].isspace()
    command = "run"
    extra: list[str] = []
    if not words or (len(words) == 1 and not new_word):
        partial = words[0] if words else ""
        extra = [c for c in COMMANDS if c.startswith(partial)]
    elif words[0] in COMMANDS:
        command, rest = words[0], rest.lstrip()[len(words[0]):].lstrip()
        words = words[1:]
    if command in ("report", "view", "plugins"):  # a directory, or nothing: the shell's own completion
        print(" ".join(c for c in ("--serve", "--port", "--force", "--rerun", "--out") if command == "view"
                       and words and not new_word and c.startswith(words[-1]) and words[-1].startswith("-")))
        return 0
    os.environ["COMP_LINE"] = f"roboicl {rest}"
    os.environ["COMP_POINT"] = str(len(os.environ["COMP_LINE"]))
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        with contextlib.suppress(SystemExit):
            hydra_query()
    text = out.getvalue()
    separator = "\n" if "\n" in text.strip() else " "
    candidates = text.split()
    done = words if new_word else words[:-1]
    candidates = _for_command(command, _embodiment_tasks(done, candidates, words[-1] if words and not new_word else ""))
    print(separator.join(extra + candidates))
    return 0


def _for_command(command: str, candidates: list[str]) -> list[str]:
    """Only the settings ``command`` reads (``hydra.*`` and ``+``/``~`` forms kept)."""
    keys = COMMANDS[command].keys
    if keys is None:
        return [c for c in candidates if re.split(r"[=.]", c.lstrip("+~"))[0] not in _NOT_RUN]
    return [c for c in candidates if re.split(r"[=.]", c.lstrip("+~"))[0] in (*keys, "hydra")]


def _embodiment_tasks(done: list[str], candidates: list[str], word: str) -> list[str]:
    """``task=``/``tasks=`` candidates: the selected embodiment's tasks only (and ``tasks=all``)."""
    chosen = [w.partition("=")[2] for w in done if w.startswith("embodiment=")]
    try:
        from . import plugins

        emb = chosen[-1] if chosen else str(compose([]).embodiment.name)
        names = sorted(t.name for t in plugins.registry().tasks_for(emb))
    except Exception:  # an embodiment that does not compose: Hydra's candidates as they are
        return candidates
    if not names:
        return candidates
    kept = [c for c in candidates if not c.startswith(("task=", "tasks="))]
    if word.startswith("task=") or word.startswith("tasks="):
        key = word.partition("=")[0]
        kept += [f"{key}={n}" for n in (["all", *names] if key == "tasks" else names)
                 if f"{key}={n}".startswith(word)]
    else:
        kept += [c for c in candidates if c.startswith(("task=", "tasks="))
                 and c.partition("=")[2] in ("", *names)]
    return kept


__all__ = ["COMMANDS", "command_help", "complete", "completion_request", "yaml_comments"]
