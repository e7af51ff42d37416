"""The wheel ships the configs and entry points: a non-editable install runs the CLI (slow)."""

from __future__ import annotations

import os
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest

from tests.support import REPO


@pytest.mark.slow
def test_non_editable_wheel_install_runs_the_cli(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO)],
                   check=True, timeout=600)
    (wheel,) = wheels.glob("roboicl-*.whl")
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    target = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                 capture_output=True, text=True, check=True).stdout.strip())
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                    str(wheel)], check=True, timeout=600)
    # Dependencies come from the test venv's site-packages as a plain path entry: its .pth files
    # (the editable install of this checkout among them) are not processed there.
    deps = [p for p in site.getsitepackages() if p.endswith("site-packages")]
    (target / "zz_deps.pth").write_text("\n".join(deps) + "\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["ROBOICL_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    where = subprocess.run([str(py), "-c", "import roboicl_core, roboicl_conf; print(roboicl_core.__file__);"
                            "print(roboicl_conf.__file__)"], capture_output=True, text=True, cwd=tmp_path,
                           env=env, check=True)
    assert all(str(target) in line for line in where.stdout.split()), where.stdout
    out = subprocess.run([str(py), "-m", "roboicl_core", "plugins"], capture_output=True, text=True,
                         cwd=tmp_path, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "memory: anchored" in out.stdout and "franka" in out.stdout
    cfg = subprocess.run([str(py), "-m", "roboicl_core", "--cfg", "job", "shots=3", "memory=first_recent"],
                         capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)
    assert cfg.returncode == 0, cfg.stderr
    assert "shots: 3" in cfg.stdout and "name: first_recent" in cfg.stdout


def test_every_config_group_folder_ships_in_the_wheel():
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    setuptools = project["tool"]["setuptools"]
    conf = REPO / "src" / "roboicl_conf"
    groups = {"roboicl_conf." + ".".join(p.relative_to(conf).parts) for p in conf.rglob("*")
              if p.is_dir() and any(p.glob("*.yaml"))}
    assert "roboicl_conf.hydra.launcher" in groups
    assert groups <= set(setuptools["packages"]), groups - set(setuptools["packages"])
    assert groups <= set(setuptools["package-data"]), groups - set(setuptools["package-data"])


def test_one_opencv_distribution_owns_cv2():
    """robosuite needs opencv-python; a second OpenCV wheel would overwrite its cv2/ files."""
    from importlib.metadata import distributions

    owners = sorted({d.metadata["Name"] for d in distributions()
                     if any(str(f).startswith("cv2/") for f in (d.files or ()))})
    assert owners == ["opencv-python"], owners
