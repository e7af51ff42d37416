"""The bounds a model reads are the bounds the executor enforces, and the arms execute them.

Every embodiment's instructions are rendered and each number they state (per-step bounds, the
continuity limit, the workspace box) is read back from the text and checked against what
``parse_act`` and the ``Executor`` do with it; the slow probes check that rows at 90 % of the
published bounds execute on every arm and axis (``roboicl_core.probes``).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from roboicl_core.instructions import instructions_text
from roboicl_core.types import EmbodimentSpec, InvalidActionReceipt, Stage, TaskSpec
from roboicl_core.validation import parse_act


def _specs() -> list[EmbodimentSpec]:
    from roboicl_bimanual.embodiment import SPEC
    from roboicl_franka.embodiment import franka_spec

    return [franka_spec(), SPEC]


TASK = TaskSpec("probe", "any", "Open", "Do it.", "A task.", (Stage("done", 100.0),), step_limit=300)


def _number(pattern: str, text: str) -> float:
    found = re.search(pattern, text)
    assert found, f"{pattern!r} is not stated in the instructions"
    return float(found.group(1))


def _row(spec: EmbodimentSpec, arm: int, translation: float, rotation: float) -> list[float]:
    row = [0.0] * spec.action_dim
    for a in range(len(spec.arms)):
        row[spec.arm_slice(a).start + 6] = 1.0
    start = spec.arm_slice(arm).start
    direction = np.array([0.6, -0.8, 0.0])  # not along one axis: the bound is a Euclidean norm
    row[start : start + 3] = list(translation * direction)
    row[start + 3 : start + 6] = list(rotation * np.array([0.0, 0.6, 0.8]))
    return row


@pytest.mark.parametrize("spec", _specs(), ids=lambda s: s.name)
def test_stated_bounds_are_the_enforced_bounds(spec):
    text = instructions_text(spec, TASK, 5, step_limit=300, train=False, calibration=None)
    t = _number(r"translation norm ≤ ([0-9.]+) m", text)
    r = _number(r"rotation-vector norm ≤ ([0-9.]+) rad", text)
    assert (t, r) == (spec.max_translation_m, spec.max_rotation_rad)
    assert _number(r"joint change exceeds ([0-9.]+) rad", text) == spec.max_joint_step_rad
    for arm in range(len(spec.arms)):
        at_bound = json.dumps({"actions": [_row(spec, arm, t, r)] * 5, "execution_note": "at the bound"})
        assert not isinstance(parse_act(at_bound, spec, 5, 0), InvalidActionReceipt)
        for over in (_row(spec, arm, 1.01 * t, 0.0), _row(spec, arm, 0.0, 1.01 * r)):
            refused = parse_act(json.dumps({"actions": [over] * 5, "execution_note": "over"}), spec, 5, 0)
            assert isinstance(refused, InvalidActionReceipt) and "exceeds the per-step bound" in refused.detail


@pytest.mark.parametrize("spec", _specs(), ids=lambda s: s.name)
def test_stated_workspace_is_the_enforced_box(spec):
    text = instructions_text(spec, TASK, 5, step_limit=300, train=False, calibration=None)
    stated = re.search(r"Workspace box .*?: x ([-0-9.]+)\.\.([-0-9.]+), y ([-0-9.]+)\.\.([-0-9.]+), "
                       r"z ([-0-9.]+)\.\.([-0-9.]+)\.", text)
    assert stated, "the workspace box is not stated"
    values = [float(v) for v in stated.groups()]
    assert values[0::2] == list(spec.workspace_low) and values[1::2] == list(spec.workspace_high)


# --------------------------------------------------------------------------------------------------
# Slow: the published bounds execute (the constant-motion probe of benchmarks/bench_bounds.py)
# --------------------------------------------------------------------------------------------------


def _embodiment(name):
    if name == "franka":
        from roboicl_franka.embodiment import FrankaEmbodiment
        from roboicl_franka.tasks import franka_task

        return FrankaEmbodiment(width=64, height=48), franka_task("lift").spec
    from roboicl_bimanual.embodiment import BimanualEmbodiment
    from roboicl_bimanual.tasks import TASKS

    return BimanualEmbodiment(render=False), TASKS[0]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["franka", "bimanual"])
def test_rows_at_ninety_percent_of_the_published_bounds_execute(name):
    from roboicl_core.probes import AXES, bound_probe

    emb, task = _embodiment(name)
    try:
        shares = {
            (arm.name, label): bound_probe(emb, task, a, axis, 0.9, calls=8).executed_share
            for a, arm in enumerate(emb.spec.arms) for axis, label in enumerate(AXES)
        }
    finally:
        emb.close()
    assert min(shares.values()) >= 0.95, shares


@pytest.mark.parametrize("spec", _specs(), ids=lambda s: s.name)
def test_stated_horizon_steps_rate_and_image_layout_are_the_run_values(spec):
    from roboicl_core.images import camera_offsets, mosaic_size

    text = instructions_text(spec, TASK, 7, step_limit=333, train=False, calibration=None)
    assert _number(r"Predict exactly (\d+) rows per act call", text) == 7
    assert _number(r"The episode ends after (\d+) steps", text) == 333
    assert _number(r"Commands run at ([0-9.]+) Hz", text) == spec.control_hz
    assert _number(r"Each action row has (\d+) numbers", text) == spec.action_dim
    if len(spec.cameras) > 1:
        width, height = mosaic_size(spec)
        assert f"one native {width}×{height} image joining {len(spec.cameras)} cameras" in text
        for cam in spec.cameras:
            x = camera_offsets(spec)[cam.name]
            assert f"`{cam.name}`" in text and f"{cam.width}×{cam.height} at x {x}–{x + cam.width}" in text


def test_the_stated_note_limit_is_the_enforced_one():
    from roboicl_core.instructions import act_tool

    spec = _specs()[0]
    text = instructions_text(spec, TASK, 5, step_limit=300, train=False, calibration=None)
    limit = int(_number(r"at most (\d+) characters", text))
    assert act_tool(spec, 5)["parameters"]["properties"]["execution_note"]["maxLength"] == limit
    row = _row(spec, 0, 0.0, 0.0)
    for note, ok in (("n" * limit, True), ("n" * (limit + 1), False)):
        parsed = parse_act(json.dumps({"actions": [row] * 5, "execution_note": note}), spec, 5, 0)
        assert isinstance(parsed, InvalidActionReceipt) is not ok
