"""Hooks of the example robot: ``embodiment=example_arm`` and its task ``place_cube``.

A second entry point of the same distribution (``example_arm`` beside ``example``): each entry
point is one plugin in ``python -m roboicl_core plugins``. Importing this module imports neither
mujoco nor the simulator side of the package; the factory does, when an embodiment is built, so
plugin discovery stays fast. The Hydra config (``conf/embodiment/example_arm.yaml``) is contributed
by the ``example`` plugin's ``roboicl_config_searchpath`` hook, which serves the whole package.
"""

from __future__ import annotations

from typing import Any

from roboicl_core import hookimpl

from .tasks import EMBODIMENT, TASKS

#: Options ``conf/embodiment/example_arm.yaml`` (or ``embodiment.<key>=...``) may set.
OPTIONS = {
    "width": "camera image width in pixels (default 640)",
    "height": "camera image height in pixels (default 480)",
    "render": "render camera images at decision points (false: state-only observations)",
    "ik_iterations": "damped-least-squares iterations per control step (default 3)",
}


def make_example_arm(**config: Any) -> Any:
    """``embodiment=example_arm``: build an ``ExampleArm`` (mujoco is imported here)."""
    unknown = sorted(set(config) - set(OPTIONS))
    if unknown:
        known = ", ".join(f"{k} ({v})" for k, v in OPTIONS.items())
        raise ValueError(
            f"unknown {EMBODIMENT} embodiment option(s) {', '.join(unknown)}; remove them from "
            f"conf/embodiment/{EMBODIMENT}.yaml or the command line. Known options: {known}"
        )
    from .arm import ExampleArm

    return ExampleArm(**config)


@hookimpl
def roboicl_register(registrar):
    registrar.embodiment(EMBODIMENT, make_example_arm)
    for task in TASKS:
        registrar.task(task)
