"""Hooks of the example robot: ``embodiment=example_arm`` and its task ``place_cube``.

A second entry point of the same distribution (``example_arm`` beside ``example``): each entry
point is one plugin in ``python -m roboicl_core plugins``. Importing this module imports neither
mujoco nor the simulator side of the package; the factory does, when an embodiment is built, so
plugin discovery stays fast. No config file: ``embodiment=example_arm`` and its options are made
from ``ExampleArm``'s signature, and ``place_cube``, the first task registered for it, is its default.
"""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.options import lazy

from .tasks import EMBODIMENT, TASKS

#: ``embodiment=example_arm``: an ``ExampleArm`` (mujoco is imported on the first build). Its options
#: are its constructor's parameters, checked by name and type by the core (``embodiment.width=320``).
make_example_arm = lazy("roboicl_example_plugin.arm:ExampleArm")


@hookimpl
def roboicl_register(registrar):
    registrar.embodiment(EMBODIMENT, make_example_arm)
    for task in TASKS:
        registrar.task(task)
