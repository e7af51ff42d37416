"""Built-in plugin ``franka``: the robosuite 1.5.2 Panda embodiment and its five tasks.

Registered through the ``roboicl`` entry point like any third-party plugin. Importing this module
imports neither robosuite nor mujoco: the factory does that when an embodiment is actually built,
so ``python -m roboicl_core plugins`` stays fast.
"""

from __future__ import annotations

from typing import Any

from roboicl_core import hookimpl

from .tasks import TASK_SPECS


def make_franka(**config: Any) -> Any:
    """``embodiment=franka``: build a ``FrankaEmbodiment`` (robosuite is imported here, lazily)."""
    from .embodiment import FrankaEmbodiment

    return FrankaEmbodiment(**config)


@hookimpl
def roboicl_register_embodiments(register):
    register("franka", make_franka)


@hookimpl
def roboicl_register_tasks(register):
    for spec in TASK_SPECS:
        register(spec)
