"""Constant-motion probes: does an embodiment execute the per-step bounds its instructions publish?

A policy that takes the instructions at their word sends every row at a fraction of the published
bound along one world axis (translation dx/dy/dz or rotation rx/ry/rz) for one arm, the other arms
holding still. Calls alternate direction in the pattern + - - + so the arm swings about its start
pose and stays in free space. Every call goes through the core ``Executor`` (IK, the continuity
guard, tracking), so the share of rows executed is what a model would see. A plugin author adding a
robot runs ``bound_probe`` over every arm and axis (``benchmarks/bench_bounds.py`` does) and lowers
the spec's ``max_translation_m`` / ``max_rotation_rad`` until rows at 90 % of them execute.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contracts import Embodiment
from .execution import Executor
from .types import ARM_ACTION_COLUMNS, ActionChunk, TaskSpec

AXES = ARM_ACTION_COLUMNS[:6]
PATTERN = (1.0, -1.0, -1.0, 1.0)


@dataclass(frozen=True)
class ProbeResult:
    executed_share: float
    """Rows executed / rows sent."""
    bound: float
    """The published bound along the probed axis (metres or radians per step)."""
    first_refusal: str
    """Type of the first controller event, or ``""``."""
    mean_residual_m: float
    """Mean EE position tracking residual of the probed arm over the executed rows."""


def bound_probe(embodiment: Embodiment, task: TaskSpec, arm: int, axis: int, fraction: float, *, calls: int = 12,
                horizon: int = 5, layout: int = 0, seed: int = 0) -> ProbeResult:
    """Send ``calls`` chunks of ``horizon`` rows at ``fraction`` of the bound along ``AXES[axis]``."""
    spec = embodiment.spec.for_task(task)
    obs = embodiment.reset(task, layout, seed)
    executor = Executor(embodiment, spec, horizon)
    bound = spec.max_translation_m if axis < 3 else spec.max_rotation_rad
    name = spec.arms[arm].name
    executed = sent = 0
    first = ""
    residuals: list[float] = []
    for c in range(calls):
        rows = np.zeros((horizon, spec.action_dim))
        for a, arm_spec in enumerate(spec.arms):
            rows[:, spec.arm_slice(a).start + 6] = obs.state.arms[arm_spec.name].gripper
        rows[:, spec.arm_slice(arm).start + axis] = PATTERN[c % len(PATTERN)] * fraction * bound
        result = executor.execute(ActionChunk(rows=rows, note="bound probe"), obs)
        executed += result.receipt.executed_steps
        sent += horizon
        if result.receipt.controller_events and not first:
            first = result.receipt.controller_events[0].type
        residuals += [s.tracking[name]["position_error_m"] for s in result.steps]
        obs = result.observation
    return ProbeResult(executed / sent, float(bound), first, float(np.mean(residuals)) if residuals else float("nan"))


__all__ = ["AXES", "PATTERN", "ProbeResult", "bound_probe"]
