"""Hook implementations of the ``bimanual`` plugin.

Importing this module imports neither mujoco nor the simulator side of the plugin; the factory
does that when an embodiment is actually built, so plugin discovery stays fast.
"""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.options import lazy

from .tasks import TASKS

#: ``embodiment=bimanual``: a ``BimanualEmbodiment`` (mujoco is imported on the first build); its
#: options (``embodiment.render=false``, ``embodiment.ik_iterations=...``) are the constructor's parameters.
make_bimanual = lazy("roboicl_bimanual.embodiment:BimanualEmbodiment")


@hookimpl
def roboicl_register(registrar):
    registrar.embodiment("bimanual", make_bimanual)
    for task in TASKS:
        registrar.task(task)
