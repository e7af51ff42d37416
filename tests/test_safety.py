"""Action safety: workspace boxes and joint limits of both embodiments, the continuity guard, a
veto plugin loaded through its entry point, and configurations refused before any model call.

The real-simulator checks share one Franka (robosuite) and one bimanual ViperX scene (about 3 s to
build together); the workspace-box checks need only each embodiment's spec, because a target
outside the box is refused before the executor asks the robot for anything.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_module
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf

from roboicl_core import plugins
from roboicl_core.evaluate import run_suite
from roboicl_core.execution import Executor
from roboicl_core.settings import resolve
from roboicl_core.types import ActCall, ActionChunk, ArmState, ModelReply, Observation, RobotState, Usage
from tests.support import REPO, toy_plugin
from tests.support import fake_provider as fp

pytestmark = pytest.mark.filterwarnings("ignore:.*ReadOnly.*:UserWarning")

SAFETY_BOX_PLUGIN = REPO / "examples" / "safety_box_plugin"
H = 5


def franka_spec():
    from roboicl_franka.embodiment import franka_spec

    return franka_spec()


def bimanual_spec():
    from roboicl_bimanual.embodiment import SPEC

    return SPEC


SPECS = {"franka": franka_spec, "bimanual": bimanual_spec}


# --------------------------------------------------------------------------------------------------
# Workspace boxes: every face of both embodiments' boxes, for every arm
# --------------------------------------------------------------------------------------------------


class MustNotMove:
    """An embodiment that fails the test if the executor asks it for joints, IK, a step or a frame."""

    def __init__(self, spec):
        self.spec = spec

    def _refuse(self, *args, **kwargs):
        raise AssertionError("the executor reached the robot for a row outside the workspace")

    joint_state = solve_ik = apply = observe = _refuse


def observation_at(spec, positions: dict[str, np.ndarray]) -> Observation:
    quat = np.array([0.0, 1.0, 0.0, 0.0])  # pointing down; the box is about positions only
    arms = {a.name: ArmState(np.zeros(a.dof), 1.0, np.r_[positions[a.name], quat]) for a in spec.arms}
    return Observation(step=0, state=RobotState(arms))


@pytest.mark.parametrize("name", sorted(SPECS))
def test_every_face_of_the_workspace_box_refuses_a_step_through_it(name):
    spec = SPECS[name]()
    lo, hi = np.asarray(spec.workspace_low, float), np.asarray(spec.workspace_high, float)
    assert lo.shape == hi.shape == (3,) and np.all(lo < hi), f"{name} declares no usable workspace box"
    centre = (lo + hi) / 2
    refused = 0
    for arm_index, arm in enumerate(spec.arms):
        for axis in range(3):
            for side, face in ((-1, lo[axis]), (+1, hi[axis])):
                where = {a.name: centre.copy() for a in spec.arms}
                where[arm.name][axis] = face - side * 0.001  # 1 mm inside the face
                rows = np.zeros((H, spec.action_dim))
                rows[:, [spec.arm_slice(i).start + 6 for i in range(len(spec.arms))]] = 1.0
                rows[:, spec.arm_slice(arm_index).start + axis] = side * 0.02  # 2 cm out per row
                result = Executor(MustNotMove(spec), spec, H).execute(ActionChunk(rows, "out"),
                                                                      observation_at(spec, where))
                r = result.receipt
                assert result.rejected and r.executed_steps == 0, (name, arm.name, axis, side)
                (event,) = r.controller_events
                assert event.type == "action_rejected_workspace" and event.action_index == 0
                assert event.rejected_action_executed is False and event.discarded_commands == H
                (violation,) = event.violations
                assert violation["arm"] == arm.name and violation["error"] == "target_outside_workspace"
                refused += 1
    assert refused == 6 * len(spec.arms)


# --------------------------------------------------------------------------------------------------
# Joint limits and the continuity guard on the real simulators
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=sorted(SPECS))
def robot(request):
    """(embodiment, observation after reset, {arm: KinematicChain}) for each real embodiment."""
    if request.param == "franka":
        from roboicl_franka.embodiment import FrankaEmbodiment
        from roboicl_franka.tasks import TASKS

        emb = FrankaEmbodiment(width=128, height=96)
        obs = emb.reset(TASKS["lift"].spec, 0, 0)
        chains = {emb.spec.arms[0].name: emb.chain}
    else:
        from roboicl_bimanual.embodiment import BimanualEmbodiment
        from roboicl_bimanual.tasks import TASKS_BY_NAME

        emb = BimanualEmbodiment(render=False)
        obs = emb.reset(TASKS_BY_NAME["pick_by_language"], 0, 0)
        chains = dict(emb._scene.chains)  # the chains solve_ik uses; their limits come from the MJCF
    yield emb, obs, chains
    emb.close()


def test_home_pose_is_inside_the_workspace_box(robot):
    emb, obs, _ = robot
    lo, hi = np.asarray(emb.spec.workspace_low), np.asarray(emb.spec.workspace_high)
    for arm in emb.spec.arms:
        p = obs.state.arms[arm.name].ee_pose[:3]
        assert np.all(lo < p) and np.all(p < hi), (emb.spec.name, arm.name, p)


def test_ik_never_leaves_the_joint_limits(robot):
    emb, obs, chains = robot
    q0 = emb.joint_state()
    for arm in emb.spec.arms:
        chain = chains[arm.name]
        pose = obs.state.arms[arm.name].ee_pose
        at_limit = 0
        for far in ([2.0, 0, 0], [0, -2.0, 0], [0, 0, 2.0], [0, 0, -2.0]):  # out of reach: IK pulls hard
            target = np.r_[pose[:3] + far, pose[3:]]
            res = chain.solve(target, q0[arm.name], iterations=60)
            assert np.all(res.q >= chain.lower - 1e-9) and np.all(res.q <= chain.upper + 1e-9), (arm.name, far)
            assert not res.success
            at_limit += int(np.any(np.isclose(res.q, chain.lower) | np.isclose(res.q, chain.upper)))
        assert at_limit >= 1, f"{arm.name}: no far target drove a joint to its limit, so clipping went untested"
        # A seed outside the limits is clipped before IK starts; the embodiment's own solve_ik agrees.
        wild = chain.upper + 1.0
        res = chain.solve(np.r_[pose[:3] + [0, 0, 2.0], pose[3:]], wild, iterations=1)
        assert np.all(res.q <= chain.upper + 1e-9)
        via = emb.solve_ik({arm.name: np.r_[pose[:3] + [2.0, 0, 0], pose[3:]]}, q0)[arm.name]
        assert np.all(via.q >= chain.lower - 1e-9) and np.all(via.q <= chain.upper + 1e-9)
    for name, q in emb.joint_state().items():
        np.testing.assert_array_equal(q, q0[name])  # solving moved nothing


def test_continuity_guard_refuses_a_target_far_from_the_robot(robot):
    """A stale observation (the EE 8 cm from where it is) makes IK ask for a joint jump: refused, no motion."""
    emb, obs, _ = robot
    q0 = emb.joint_state()
    arm = emb.spec.arms[0]
    stale_pose = obs.state.arms[arm.name].ee_pose.copy()
    stale_pose[:3] += [0.0, 0.08, 0.0] if emb.spec.name == "franka" else [0.08, 0.0, 0.0]
    stale = replace(obs, state=RobotState({**obs.state.arms,
                                           arm.name: replace(obs.state.arms[arm.name], ee_pose=stale_pose)}))
    rows = np.zeros((H, emb.spec.action_dim))
    rows[:, [emb.spec.arm_slice(i).start + 6 for i in range(len(emb.spec.arms))]] = 1.0
    result = Executor(emb, emb.spec, H).execute(ActionChunk(rows, "hold"), stale)
    assert result.rejected and result.receipt.executed_steps == 0
    (event,) = result.receipt.controller_events
    assert event.type == "action_rejected_ik_continuity" and event.action_index == 0
    assert {v["error"] for v in event.violations} == {"joint_target_jump"}
    # Even a zero increment from the stale pose jumps: no scale of the row passes.
    assert [v["largest_admissible_scale"] for v in event.violations] == [0.0]
    assert {v["arm"] for v in event.violations} == {arm.name}
    for name, q in emb.joint_state().items():
        np.testing.assert_array_equal(q, q0[name])


# --------------------------------------------------------------------------------------------------
# The example safety plugin, loaded through its entry point
# --------------------------------------------------------------------------------------------------


class TwoCallModel:
    """First a chunk that leaves the safety box, then holding still; records what it sees."""

    name = label = "two_calls"
    privileged = False

    def __init__(self):
        self.seen: list[dict] = []

    def start_episode(self, info):
        self.embodiment = info.embodiment

    def propose(self, request):
        self.seen.append({"joints": self.embodiment.joint_state()["arm"].copy(),
                          "tool_results": [json.loads(m["output"]) for m in request.to_json()["messages"]
                                           if m.get("type") == "tool_result"]})
        rows = np.zeros((H, 7))
        rows[:, 6] = 1.0
        if len(self.seen) == 1:
            rows[:, 0] = 0.02  # +2 cm along x per row: the box ends 5 cm ahead of the tool
        args = json.dumps({"actions": rows.tolist(), "execution_note": "reach" if len(self.seen) == 1 else "wait"})
        return ModelReply(call=ActCall(f"call_{len(self.seen)}", args), usage=Usage(calls=1))


def toy_settings(tmp_path, *overrides: str):
    with initialize_config_module("roboicl_conf", version_base="1.3"):
        cfg = compose("config", overrides=[
            "embodiment=toy_arm", "layouts=[0]", "video=false", f"run_dir={tmp_path / 'run'}",
            f"demo_store={tmp_path / 'demos'}", *overrides,
        ])
    return cfg


def test_safety_box_plugin_vetoes_and_the_model_reads_why(third_party, tmp_path, monkeypatch):
    from tests.support.toy_arm import HOME_Q, ToyArm

    probe = ToyArm()
    home = probe.ee_pose()[:3]  # the tool frame at the start of every episode
    probe.close()
    lo, hi = home - [0.1, 0.1, 0.1], home + [0.05, 0.1, 0.1]
    monkeypatch.setenv("ROBOICL_SAFETY_BOX", ",".join(f"{v:.4f}" for v in (*lo, *hi)))
    monkeypatch.setenv("ROBOICL_SAFETY_BOX_EMBODIMENTS", "toy_arm")
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    third_party("roboicl-safety-box", {"safety_box": "roboicl_safety_box.plugin"}, SAFETY_BOX_PLUGIN / "src")
    info = {p.name: p for p in plugins.manager().info()}
    assert info["safety_box"].hooks == ["roboicl_before_act"] and not info["safety_box"].builtin

    settings = resolve(OmegaConf.to_container(toy_settings(tmp_path, f"step_limit={2 * H}"), resolve=True),
                       plugins.registry())
    model = TwoCallModel()
    (row,) = run_suite(settings, progress=False, model=model)
    assert row["rejected_calls"] == 1 and row["executed_chunks"] == 2 and row["steps"] == 2 * H

    first, second = model.seen[:2]
    np.testing.assert_array_equal(second["joints"], first["joints"])  # the vetoed chunk never moved
    np.testing.assert_allclose(first["joints"], HOME_Q, atol=1e-9)
    (receipt,) = second["tool_results"]
    assert receipt["executed_steps"] == 0
    (event,) = receipt["controller_events"]
    assert event["type"] == "action_vetoed" and event["rejected_action_executed"] is False
    assert event["reason"].startswith("safety box: row 2 would take the arm end effector to [")
    assert "outside the allowed box" in event["reason"] and "Keep every accumulated target" in event["reason"]
    stored = [json.loads(line) for line in
              (Path(settings.run_dir) / "episodes" / row["key"] / "receipts.jsonl").read_text().splitlines()]
    assert stored[0]["receipt"] == receipt  # the run directory shows the same receipt

    # The box applies only to the embodiments it names.
    monkeypatch.setenv("ROBOICL_SAFETY_BOX_EMBODIMENTS", "franka")
    model = TwoCallModel()
    settings = replace(settings, run_dir=str(tmp_path / "other"))
    (row,) = run_suite(settings, progress=False, model=model)
    assert row["rejected_calls"] == 0


def test_safety_box_checks_only_dispatched_rows_and_refuses_a_bad_box(monkeypatch):
    import sys

    sys.path.insert(0, str(SAFETY_BOX_PLUGIN / "src"))
    try:
        from roboicl_safety_box import SafetyBox, active_box, configure, plugin
    finally:
        sys.path.remove(str(SAFETY_BOX_PLUGIN / "src"))
    from tests.support.toy_arm import TOY_ARM_SPEC

    spec = TOY_ARM_SPEC
    obs = observation_at(spec, {"arm": np.array([0.0, 0.0, 0.5])})
    rows = np.zeros((H, 7))
    rows[3:, 2] = 0.03  # rows 3 and 4 rise above z = 0.52
    chunk = ActionChunk(rows, "up")
    configure(SafetyBox((-1.0, -1.0, 0.0), (1.0, 1.0, 0.52)))
    try:
        from dataclasses import replace

        from roboicl_core.contracts import ActContext

        context = ActContext(step=obs.step, spec=spec, state=obs.state, observation=obs, dispatched_steps=H)
        assert "row 3" in plugin.roboicl_before_act(chunk=chunk, context=context)
        assert plugin.roboicl_before_act(chunk=chunk, context=replace(context, dispatched_steps=3)) is None
    finally:
        configure(None)
    for bad in ("1,2,3", "a,b,c,d,e,f", "0,0,0,0,0,0"):
        monkeypatch.setenv("ROBOICL_SAFETY_BOX", bad)
        with pytest.raises(ValueError, match="ROBOICL_SAFETY_BOX|below the upper corner"):
            active_box()
    monkeypatch.delenv("ROBOICL_SAFETY_BOX")
    assert active_box() is None


# --------------------------------------------------------------------------------------------------
# Bad configurations fail before any model call (and before any simulator starts)
# --------------------------------------------------------------------------------------------------


@pytest.fixture
def provider_cfg(third_party, tmp_path):
    """Compose a toy-arm config whose model is litellm against a local provider that records calls."""
    third_party(toy_plugin.DIST, toy_plugin.ENTRY_POINTS, toy_plugin.ROOT)
    rows = np.zeros((H, 7))
    rows[:, 6] = 1.0
    with fp.FakeProvider(lifetime_s=60, default=fp.tool_call({"actions": rows.tolist(),
                                                              "execution_note": "hold"})) as srv:

        def make(*overrides: str):
            return toy_settings(tmp_path, "model=litellm", "model.name=openai/fake-vlm",
                                f"model.api_base={srv.url}/v1", "model.api_key=sk-local-server-key-0",
                                f"step_limit={H}", *overrides)

        yield make, srv, tmp_path / "run"


@pytest.mark.parametrize("overrides,needle", [
    (("shots=1", "blocks_per_demo=20", "memory_slots=12"), "image"),
    (("horizon=60",), "above the act tool's limit of 50"),
    (("task=lift",), "task 'lift' belongs to embodiment 'franka', not 'toy_arm'"),
    (("task=nope",), "unknown task 'nope' for embodiment 'toy_arm'; "
                                                      "known tasks: reach"),
    (("memory=nope",), "Could not find 'memory/nope'"),
])
def test_bad_configurations_fail_before_any_model_call(provider_cfg, capsys, overrides, needle):
    from roboicl_core.app import run_command

    make, srv, run_dir = provider_cfg
    try:
        cfg = make(*overrides)
    except MissingConfigException as exc:  # a group option that does not exist: Hydra lists the options
        assert needle in str(exc) and "Available options" in str(exc)
    else:
        with pytest.raises(SystemExit) as info:
            run_command(cfg)
        assert info.value.code == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("roboicl: error: ") and needle in err and len(err.splitlines()) == 1, err
        if "image" in needle:
            assert "50" in err
    assert srv.requests == []  # no model call
    assert not run_dir.exists()  # nothing started: no run directory, no simulator, no results


def test_a_good_configuration_reaches_the_provider(provider_cfg, capsys):
    """The control for the test above: the same setup without the mistake does call the model."""
    from roboicl_core.app import run_command

    make, srv, run_dir = provider_cfg
    run_command(make())
    assert len(srv.requests) >= 1 and (run_dir / "results.jsonl").exists()
    assert "sk-local-server-key-0" not in (run_dir / "config.yaml").read_text()
