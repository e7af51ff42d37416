"""Helpers shared by the tests (and benchmarks/bench_memory.py): the toy MuJoCo arm and its plugin,
a fake provider server, trajectory and request builders, a scripted list model.

    from tests.support import REPO
    from tests.support.toy_arm import ToyArm
"""

from __future__ import annotations

import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
EXAMPLE_PLUGIN = REPO / "examples" / "roboicl-example-plugin"


def fake_distribution(root: Path, name: str, entry_points: dict[str, str], version: str = "0.1.0") -> Path:
    """A minimal ``*.dist-info`` so importlib.metadata sees entry points without pip."""
    dist = root / f"{name.replace('-', '_')}-{version}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = "\n".join(f"{k} = {v}" for k, v in entry_points.items())
    (dist / "entry_points.txt").write_text(textwrap.dedent(f"[roboicl]\n{lines}\n"))
    return dist
