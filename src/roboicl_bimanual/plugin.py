"""Hook implementations of the ``bimanual`` plugin.

Importing this module imports neither mujoco nor the simulator side of the plugin; the factory
does that when an embodiment is actually built, so plugin discovery stays fast.
"""

from __future__ import annotations

from typing import Any

from roboicl_core import hookimpl

from .tasks import TASKS

#: Options ``roboicl_conf/embodiment/bimanual.yaml`` (or ``embodiment.<key>=...``) may set.
OPTIONS = {
    "render": "render camera images at decision points (false: state-only observations)",
    "ik_iterations": "most damped-least-squares iterations per control step (default 20; stops at the tolerance)",
}


def make_bimanual(**config: Any) -> Any:
    """``embodiment=bimanual``: build a ``BimanualEmbodiment`` (mujoco is imported here)."""
    unknown = sorted(set(config) - set(OPTIONS))
    if unknown:
        known = ", ".join(f"{k} ({v})" for k, v in OPTIONS.items())
        raise ValueError(
            f"unknown bimanual embodiment option(s) {', '.join(unknown)}; remove them from "
            f"roboicl_conf/embodiment/bimanual.yaml or the command line. Known options: {known}"
        )
    from .embodiment import BimanualEmbodiment

    return BimanualEmbodiment(**config)


@hookimpl
def roboicl_register_embodiments(register):
    register("bimanual", make_bimanual)


@hookimpl
def roboicl_register_tasks(register):
    for task in TASKS:
        register(task)
