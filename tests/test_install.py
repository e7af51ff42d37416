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

    from setuptools import find_namespace_packages

    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    setuptools = project["tool"]["setuptools"]
    find = setuptools["packages"]["find"]  # discovery, as setuptools runs it when it builds the wheel
    found = set(find_namespace_packages(where=str(REPO / find["where"][0]), exclude=find["exclude"]))
    src = REPO / "src"
    groups = {".".join(p.relative_to(src).parts) for p in src.rglob("*")
              if p.is_dir() and any(p.glob("*.yaml"))}
    assert {"roboicl_conf.hydra.launcher", "roboicl_litellm.conf.budget"} <= groups
    assert groups <= found, groups - found
    assert "*.yaml" in setuptools["package-data"]["*"]
    assert not any("__pycache__" in p or "egg-info" in p for p in found)


def test_one_opencv_distribution_owns_cv2():
    """robosuite needs opencv-python; a second OpenCV wheel would overwrite its cv2/ files."""
    from importlib.metadata import distributions

    owners = sorted({d.metadata["Name"] for d in distributions()
                     if any(str(f).startswith("cv2/") for f in (d.files or ()))})
    assert owners == ["opencv-python"], owners


# Run in the test venv with every module that only the extras bring made unimportable, as in the venv
# `make run` builds (`pip install -e .`, no extras).
_WITHOUT_EXTRAS = """
import runpy, sys
blocked = frozenset(sys.argv[1].split(","))
class Refuse:  # a meta path finder ahead of the real ones
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in blocked:
            raise ModuleNotFoundError(f"No module named {name!r} (not installed by make run)", name=name)
sys.meta_path.insert(0, Refuse())
sys.argv = ["roboicl", *sys.argv[2:]]
runpy.run_module("roboicl_core", run_name="__main__")
"""


def _modules_only_the_extras_bring() -> set[str]:
    """Top-level modules of the installed distributions that roboicl's own requirements do not pull in."""
    from importlib.metadata import PackageNotFoundError, distribution, distributions, packages_distributions

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    needed, todo = set(), ["roboicl"]
    while todo:
        name = canonicalize_name(todo.pop())
        if name in needed:
            continue
        needed.add(name)
        try:
            requires = distribution(name).requires or []
        except PackageNotFoundError:  # an optional platform requirement
            continue
        todo += [r.name for r in map(Requirement, requires) if r.marker is None or r.marker.evaluate({"extra": ""})]
    extras = {canonicalize_name(d.metadata["Name"]) for d in distributions()} - needed - {"pip"}
    ours = {p.name for p in (REPO / "src").iterdir()}
    return {module for module, dists in packages_distributions().items()
            if module not in ours and all(canonicalize_name(d) in extras for d in dists)}


@pytest.mark.slow
def test_the_main_job_needs_no_package_that_only_an_extra_installs(tmp_path):
    blocked = _modules_only_the_extras_bring()
    assert {"mlflow", "wandb", "ray", "mypy", "hypothesis", "joblib"} <= blocked  # the test extra's, present here
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "LITELLM_LOCAL_MODEL_COST_MAP": "True"}
    out = subprocess.run([sys.executable, "-c", _WITHOUT_EXTRAS, ",".join(sorted(blocked)), "embodiment=franka",
                          "shots=1", "layouts=1", f"demo_store={tmp_path / 'demos'}", f"hydra.run.dir={tmp_path / 'run'}"],
                         capture_output=True, text=True, cwd=tmp_path, env=env, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "run" / "summary.md").is_file() and (tmp_path / "run" / "results.json").is_file()
