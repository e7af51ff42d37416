"""What a plugin author tests: the hooks, the Embodiment contract, the expert, the installed plugin.

Run from this directory with ``pytest`` once the package is importable (``pip install .``, or
``PYTHONPATH=src``). Only the last test needs the package installed: it is skipped otherwise.
"""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest
from roboicl_example_plugin import arm_plugin
from roboicl_example_plugin.tasks import MIN_CUBE_PAD_DISTANCE_M, PLACE_CUBE, make_layout

from roboicl_core.contracts import Embodiment, Expert
from roboicl_core.demo_store import record_demonstration
from roboicl_core.horizon import horizon_for
from roboicl_core.options import OptionError, conform
from roboicl_core.settings import auto_blocks
from roboicl_core.types import TaskSpec


@pytest.fixture(scope="module")
def arm():
    emb = arm_plugin.make_example_arm(width=64, height=48)
    yield emb
    emb.close()


def test_hooks_register_the_robot_and_its_task():
    embodiments: dict = {}
    tasks: list[TaskSpec] = []

    class Registrar:  # what roboicl_register(registrar) receives, reduced to the two kinds used here
        embodiment = embodiments.__setitem__
        task = tasks.append

    arm_plugin.roboicl_register(registrar=Registrar)
    assert list(embodiments) == ["example_arm"]
    assert [(t.embodiment, t.name) for t in tasks] == [("example_arm", "place_cube")]


def test_unknown_option_names_the_known_ones():
    # The core checks a factory's options against its signature, by name and by type.
    with pytest.raises(OptionError, match="example_arm takes no option colour.*Known options: width=640"):
        conform("embodiment", "example_arm", arm_plugin.make_example_arm, {"colour": "red"})
    with pytest.raises(OptionError, match="embodiment.width='wide' is not valid"):
        conform("embodiment", "example_arm", arm_plugin.make_example_arm, {"width": "wide"})
    with pytest.raises(ValueError, match="embodiment.width"):
        arm_plugin.make_example_arm(width=0)


def test_the_arm_meets_the_embodiment_contract(arm):
    assert isinstance(arm, Embodiment)
    spec = arm.spec
    assert spec.action_dim == 7 and spec.arm_names == ("arm",) and spec.camera_names == ("front",)
    obs = arm.reset(PLACE_CUBE, layout=0, seed=0)
    assert obs.step == 0 and set(obs.images) == {"front"} and obs.images["front"].shape == (48, 64, 3)
    assert obs.images["front"].std() > 5  # a real picture, not a blank frame
    assert arm.observe(render=False).images == {}
    state = obs.state.arms["arm"]
    assert state.joints.shape == (6,) and state.gripper == 1.0
    # The IK chain built from the MuJoCo model agrees with MuJoCo's own forward kinematics.
    np.testing.assert_allclose(arm.chain.fk(state.joints)[:3], state.ee_pose[:3], atol=1e-6)
    calib = arm.calibration()["front"]
    assert calib.intrinsics.shape == (3, 3) and calib.width == 64 and calib.height == 48
    assert arm.progress().score == 0.0 and isinstance(arm.expert(), Expert)


def test_layouts_are_deterministic_and_keep_cube_and_pad_apart():
    assert make_layout(3) == make_layout(3) and make_layout(3) != make_layout(4)
    for i in range(50):
        lay = make_layout(PLACE_CUBE.demo_layout(i))
        assert np.hypot(*np.subtract(lay.cube_xy, lay.pad_xy)) >= MIN_CUBE_PAD_DISTANCE_M


def test_expert_demonstration_succeeds_and_is_long_enough_for_one_shot(arm):
    # At shots=1 a TRAIN bundle takes J=12 windows of H rows: N-1-H >= (J-1)H frames are needed.
    h, j = horizon_for(PLACE_CUBE.step_limit), auto_blocks(1)
    traj = record_demonstration(arm, PLACE_CUBE, PLACE_CUBE.demo_layout(0), seed=0)
    assert traj.success and arm.progress().stages == ("reach", "grasp", "lift", "place")
    assert traj.num_frames - 1 - h >= (j - 1) * h, traj.num_frames
    assert traj.num_frames - 1 < PLACE_CUBE.step_limit
    grippers = traj.actions[:, 6]
    assert np.count_nonzero(np.diff(grippers)) == 2  # one grasp, one release


def test_installed_plugin_is_discovered(monkeypatch):
    try:
        importlib.metadata.distribution("roboicl-example-plugin")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("roboicl-example-plugin is not installed (pip install . first)")
    from roboicl_core import plugins

    monkeypatch.setenv("ROBOICL_DISABLE_PLUGIN_AUTOLOAD", "0")
    plugins.reload()
    reg = plugins.registry()
    assert "example_arm" in reg.names("embodiment") and "gripper_events" in reg.names("memory")
    assert reg.task("example_arm", "place_cube") == PLACE_CUBE
    # No config files: its groups are made from the factories' signatures.
    assert not any("roboicl_example_plugin" in p for p in plugins.config_searchpaths())
