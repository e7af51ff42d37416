"""Built-in plugin ``franka``: the robosuite 1.5.2 Panda embodiment and its five tasks.

Registered through the ``roboicl`` entry point like any third-party plugin. Importing this module
imports neither robosuite nor mujoco: the factory does that when an embodiment is actually built,
so ``python -m roboicl_core plugins`` stays fast.
"""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.options import lazy

from .tasks import TASK_SPECS

#: ``embodiment=franka``: a ``FrankaEmbodiment`` (robosuite is imported on the first build); its
#: options (``embodiment.width=...``) are the constructor's parameters.
make_franka = lazy("roboicl_franka.embodiment:FrankaEmbodiment")


@hookimpl
def roboicl_register(registrar):
    registrar.embodiment("franka", make_franka)
    for spec in TASK_SPECS:
        registrar.task(spec)
