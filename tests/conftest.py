"""Test-wide settings: headless rendering, no litellm network, only built-in plugins by default."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.support import fake_distribution

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
os.environ["ROBOICL_DISABLE_PLUGIN_AUTOLOAD"] = "1"

from hydra_plugins.roboicl_searchpath import register as _register_searchpath  # noqa: E402

_register_searchpath()  # the compose API in tests sees plugin config directories too


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """Make extra distributions visible and enable third-party autoload for one test."""
    from roboicl_core import plugins

    monkeypatch.setenv("ROBOICL_DISABLE_PLUGIN_AUTOLOAD", "0")

    def add(name: str, entry_points: dict[str, str], *paths: Path) -> None:
        site = tmp_path / f"site-{name}"
        fake_distribution(site, name, entry_points)
        for p in (site, *paths):
            monkeypatch.syspath_prepend(str(p))
        plugins.reload()

    yield add
    monkeypatch.undo()
    plugins.reload()
