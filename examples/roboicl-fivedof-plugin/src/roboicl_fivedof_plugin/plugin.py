"""Hooks of the fivedof plugin: ``embodiment=fivedof``, its task ``lift_block`` and ``gate=small_steps``.

Importing this module imports no simulator: ``lazy`` imports ``arm`` (and mujoco) when an arm is built,
so ``python -m roboicl_core plugins`` stays fast. No config files: each option is a factory parameter.
"""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.contracts import Registrar
from roboicl_core.options import lazy

from .gate import SmallStepGate
from .tasks import EMBODIMENT, TASKS

make_fivedof = lazy("roboicl_fivedof_plugin.arm:FiveDofArm")


@hookimpl
def roboicl_register(registrar: Registrar) -> None:
    registrar.embodiment(EMBODIMENT, make_fivedof)
    for task in TASKS:  # the first one is the embodiment's default task
        registrar.task(task)
    registrar.gate("small_steps", SmallStepGate)
