"""Test-wide settings: headless rendering, no litellm network, only built-in plugins by default."""

from __future__ import annotations

import os
import sys
import textwrap
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
os.environ["ROBOICL_DISABLE_PLUGIN_AUTOLOAD"] = "1"

sys.path.insert(0, str(Path(__file__).parent))  # tests/toy_arm.py and friends

from hydra_plugins.roboicl_searchpath import register as _register_searchpath  # noqa: E402

_register_searchpath()  # the compose API in tests sees plugin config directories too

REPO = Path(__file__).resolve().parent.parent
EXAMPLE_PLUGIN = REPO / "examples" / "roboicl-example-plugin"


def fake_distribution(root: Path, name: str, entry_points: dict[str, str], version: str = "0.1.0") -> Path:
    """A minimal ``*.dist-info`` so importlib.metadata sees entry points without pip."""
    dist = root / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (dist / "entry_points.txt").write_text(textwrap.dedent(f"[roboicl]\n{lines}\n"))
    return dist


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
