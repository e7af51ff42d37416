"""The toy arm as a third-party plugin: embodiment ``toy_arm`` and its ``reach`` task (no config files).

Crash, secrets and safety tests run real ``python -m roboicl_core`` processes; those need an
embodiment that is registered the way a pip-installed package would be (an entry point in the
``roboicl`` group) and fast enough that a suite of several episodes takes a second or two.
``toy_site(root)`` writes the ``*.dist-info`` that makes this module such a package without pip.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from roboicl_core import hookimpl
from tests.support import REPO, fake_distribution

#: The directory the entry point imports ``tests.support.toy_plugin`` from: the repository root.
ROOT = REPO
DIST = "roboicl-toy-arm"
ENTRY_POINTS = {"toy_arm": "tests.support.toy_plugin"}


def make_toy_arm(ik_iterations: int | None = None) -> Any:
    """``embodiment=toy_arm``; its config group option is made from this signature.

    Options:
        ik_iterations: damped-least-squares iterations per control step; null: the arm's own
    """
    from tests.support.toy_arm import ToyArm  # mujoco is imported when an embodiment is built, not at discovery

    arm = ToyArm()
    if ik_iterations is not None:
        arm.ik_iterations = ik_iterations
    return arm


@hookimpl
def roboicl_register(registrar):
    from tests.support.toy_arm import REACH_TASK

    registrar.embodiment("toy_arm", make_toy_arm)
    registrar.task(REACH_TASK)


def toy_site(root: Path) -> Path:
    """A site directory holding the toy plugin's dist-info (put it and ``ROOT`` on the path)."""
    site = Path(root) / "site-toy"
    if not (site / f"{DIST.replace('-', '_')}-0.1.0.dist-info").exists():
        fake_distribution(site, DIST, ENTRY_POINTS)
    return site


def toy_env(root: Path, **extra: str) -> dict[str, str]:
    """Environment for a subprocess that sees the toy plugin through the entry-point mechanism."""
    site = toy_site(root)
    env = dict(os.environ)
    env.update(
        PYTHONPATH=os.pathsep.join([str(site), str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        ROBOICL_DISABLE_PLUGIN_AUTOLOAD="0",
        ROBOICL_DEMO_STORE=str(Path(root) / "demos"),
        MUJOCO_GL=env.get("MUJOCO_GL", "egl"),
        LITELLM_LOCAL_MODEL_COST_MAP="True",
    )
    env.update(extra)
    return env
