"""The offline scripted model as an attentive policy: it reads its receipts and corrects as told."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from roboicl_core.contracts import EpisodeInfo
from roboicl_core.grammar import ToolResult
from roboicl_core.types import ArmSpec, ArmState, EmbodimentSpec, Observation, RobotState, Stage, TaskSpec
from roboicl_models.scripted import NOISE_KINDS, WORKSPACE_MARGIN_M, ScriptedModel

SPEC = EmbodimentSpec(
    name="stub", description="", arms=(ArmSpec("arm", ("j1",), "tip"),), cameras=(),
    workspace_low=(-0.5, -0.5, 0.0), workspace_high=(0.5, 0.5, 0.3),
)
TASK = TaskSpec("t", "stub", "Open", "", "", (Stage("done", 100.0),), step_limit=100)
ROW = [0.02, 0.0, 0.01, 0.0, 0.0, 0.1, 1.0]


class StubEmbodiment:
    spec = SPEC

    def __init__(self, z: float = 0.28):
        self.z = z

    def expert(self):
        return SimpleNamespace(reset=lambda: None, plan=lambda h: np.array([ROW] * h, float), note="")

    def observe(self, render: bool = False) -> Observation:
        pose = np.array([0.0, 0.0, self.z, 1.0, 0.0, 0.0, 0.0])
        return Observation(0, RobotState({"arm": ArmState(np.zeros(1), 1.0, pose)}))


def _model(z: float = 0.28, horizon: int = 4, **kw) -> ScriptedModel:
    model = ScriptedModel(**kw)
    model.start_episode(EpisodeInfo(TASK, SPEC, horizon, 0, 0, "ep", embodiment=StubEmbodiment(z)))
    return model


def _rows(reply) -> np.ndarray:
    return np.array(json.loads(reply.call.arguments)["actions"])


def _request(call_id: str, receipt: dict):
    return SimpleNamespace(messages=(ToolResult(call_id, json.dumps(receipt)),), estimated_tokens=100,
                           cacheable_share=0.5)


CONTINUITY = {"executed_steps": 0, "controller_events": [{
    "type": "action_rejected_ik_continuity", "action_index": 0,
    "violations": [{"arm": "arm", "error": "joint_target_jump", "largest_admissible_scale": 0.4}]}]}
WORKSPACE = {"executed_steps": 2, "controller_events": [{
    "type": "action_rejected_workspace", "action_index": 2,
    "violations": [{"arm": "arm", "error": "target_outside_workspace"}]}]}
CLEAN = {"executed_steps": 4, "controller_events": []}


def test_attentive_is_on_with_noise_and_off_without():
    assert ScriptedModel(noise_m=0.005).attentive and not ScriptedModel().attentive
    assert not ScriptedModel(noise_m=0.005, attentive=False).attentive
    with pytest.raises(ValueError, match="model.attentive"):
        ScriptedModel(attentive="yes")


def test_a_continuity_refusal_scales_the_next_rows_to_the_admissible_scale_then_recovers():
    model = _model(attentive=True)
    first = model.propose(_request("none", {}))
    assert np.allclose(_rows(first), [ROW] * 4)
    second = _rows(model.propose(_request(first.call.call_id, CONTINUITY)))
    assert np.allclose(second[:, :6], 0.9 * 0.4 * np.array(ROW[:6]))  # a margin below the scale
    assert np.allclose(second[:, 6], 1.0)  # the gripper target is absolute: never scaled
    third = model.propose(_request(model._last_call_id, CLEAN))
    assert np.allclose(_rows(third)[:, :6], 1.5 * 0.36 * np.array(ROW[:6]))


def test_a_receipt_of_an_older_call_is_not_read_as_the_latest():
    model = _model(attentive=True)
    model.propose(_request("none", {}))
    rows = _rows(model.propose(_request("someone_else", CONTINUITY)))
    assert np.allclose(rows, [ROW] * 4)


def test_a_workspace_refusal_keeps_later_targets_inside_the_stated_box():
    model = _model(attentive=True)
    first = model.propose(_request("none", {}))
    rows = _rows(model.propose(_request(first.call.call_id, WORKSPACE)))
    z = 0.28 + np.cumsum(rows[:, 2])
    assert z.max() <= 0.3 - WORKSPACE_MARGIN_M + 1e-9  # the box top minus the margin
    assert np.allclose(rows[:, 0], ROW[0])  # the free axes are untouched


def test_an_inattentive_model_ignores_its_receipts():
    model = _model(attentive=False)
    first = model.propose(_request("none", {}))
    assert np.allclose(_rows(model.propose(_request(first.call.call_id, CONTINUITY))), [ROW] * 4)


def test_a_model_pushed_outside_the_box_steps_back_inside_after_a_workspace_refusal():
    model = _model(z=0.305, attentive=True)  # the arm sits 5 mm above the box top
    first = model.propose(_request("none", {}))
    rows = _rows(model.propose(_request(first.call.call_id, WORKSPACE)))
    z = 0.305 + np.cumsum(rows[:, 2])  # the executor accumulates from the observed pose
    assert z.max() <= 0.3 - WORKSPACE_MARGIN_M + 1e-9
    assert np.linalg.norm(rows[:, :3], axis=1).max() <= SPEC.max_translation_m


def _target_errors(kind: str) -> np.ndarray:
    """Accumulated target error (noisy minus clean) of one chunk, per row, for ``noise_kind``."""
    model = _model(noise_m=0.002, noise_kind=kind, attentive=False, horizon=400)
    rows = _rows(model.propose(_request("none", {})))
    return np.cumsum(rows[:, :3] - np.array(ROW[:3]), axis=0)


def test_noise_kinds_put_the_error_where_they_say():
    call = _target_errors("call")  # one aim error per call: every row's target shifted alike
    assert np.abs(call[0]).max() > 0 and np.allclose(call, call[0])
    target = _target_errors("target")  # independent per-row target errors of noise_m each
    assert 0.0015 < target.std(axis=0).mean() < 0.0025
    row = _target_errors("row")  # errors on each increment: the targets random-walk away
    assert np.abs(row[-100:]).mean() > 4 * np.abs(target[-100:]).mean()
    assert set(NOISE_KINDS) == {"row", "target", "call"}
    with pytest.raises(ValueError, match="model.noise_kind"):
        ScriptedModel(noise_kind="gaussian")
