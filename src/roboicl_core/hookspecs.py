"""The public plugin API of RoboICL: every hook a plugin may implement.

A plugin is any module or object with functions named like these hooks and decorated with
``roboicl_core.hookimpl``. What a plugin contributes it registers in ``roboicl_register(registrar)``,
one named method per kind (``registrar.embodiment(...)``, ``registrar.task(...)``, ``.model``,
``.memory``, ``.gate``, ``.demo_source``), each with a name and a factory. Built-in plugins use
exactly the same hooks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # the types hooks are called with; imported for annotations only (as tox does)
    from .contracts import ActContext, EpisodeContext, Registrar, RunContext
    from .types import ActionChunk, ResultRow

hookspec = pluggy.HookspecMarker("roboicl")
hookimpl = pluggy.HookimplMarker("roboicl")


@hookspec
def roboicl_register(registrar: Registrar) -> None:
    """Register what this plugin contributes: ``registrar.embodiment(name, factory)``, ``.task(spec)``, ``.model``, ..."""


@hookspec
def roboicl_config_searchpath() -> list[str] | str | None:
    """Hydra config search paths this plugin contributes (``pkg://mypackage.conf`` or ``file://...``)."""


@hookspec(firstresult=True)
def roboicl_before_act(chunk: ActionChunk, context: ActContext) -> str | None:
    """Veto seam before a chunk executes: the first plugin to return a reason rejects it; None passes."""


@hookspec
def roboicl_episode_start(context: EpisodeContext) -> None:
    """Observer: an episode is about to run (context: task, layout, seed, run directory)."""


@hookspec
def roboicl_episode_end(context: EpisodeContext, result: ResultRow) -> None:
    """Observer: an episode finished with ``result`` (its ``results.jsonl`` row)."""


@hookspec
def roboicl_run_end(context: RunContext) -> None:
    """Observer: a suite finished and its reports are written (context: run_dir, settings, rows, summary)."""


@hookspec
def roboicl_run_stopped(context: RunContext, error: BaseException) -> None:
    """Observer: a suite stopped before its end (``error``: the exception, interrupt or exit that stopped it)."""
