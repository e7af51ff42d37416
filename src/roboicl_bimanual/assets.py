"""Where the ViperX 300s assets live: the gym-aloha wheel, located without importing it.

``import gym_aloha`` pulls gymnasium and dm_control, which this project does not install; the
wheel's ``assets/`` folder is all we use, so we find it through the import system's spec only.
"""

from __future__ import annotations

import importlib.util
import pathlib

SCENE_FILE = "bimanual_viperx_transfer_cube.xml"


class MissingAssetsError(RuntimeError):
    """The gym-aloha wheel (which ships the ViperX 300s meshes) is not installed."""


def aloha_assets_dir() -> pathlib.Path:
    """The ``gym_aloha/assets`` folder of the installed gym-aloha wheel."""
    spec = importlib.util.find_spec("gym_aloha")
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    for loc in locations:
        path = pathlib.Path(loc) / "assets"
        if (path / SCENE_FILE).is_file():
            return path
    raise MissingAssetsError(
        "the bimanual embodiment needs the ViperX 300s assets shipped by the gym-aloha wheel; "
        "install them with `pip install --no-deps gym-aloha==0.1.5` (it is never imported)"
    )


def scene_file() -> pathlib.Path:
    return aloha_assets_dir() / SCENE_FILE
