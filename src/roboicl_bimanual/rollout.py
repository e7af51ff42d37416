"""Run the scripted expert through the core executor (no model, no requests).

Used by the tests, the benchmark and anyone who wants to check that a task is solvable: the
expert's chunks go through exactly the validation, IK, continuity and tracking guards a model's do.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np

from roboicl_core.execution import Executor
from roboicl_core.grammar import MAX_NOTE_CHARS
from roboicl_core.types import ControllerEvent, InvalidActionReceipt, Progress, TaskSpec
from roboicl_core.validation import parse_act


@dataclass
class ExpertRollout:
    task: str
    layout: int
    progress: Progress
    steps: int
    chunks: int
    rejected: int
    interrupted: int
    stage_history: list[tuple[str, int]] = field(default_factory=list)
    events: list[ControllerEvent] = field(default_factory=list)
    wall_s: float = 0.0
    """Wall time of the control loop (planning, validation, IK, physics), without the reset."""


def run_expert(embodiment, task: TaskSpec, layout: int, *, horizon: int = 10, seed: int = 0,
               step_limit: int | None = None, max_rejections: int = 20) -> ExpertRollout:
    """One episode of ``task`` on ``layout`` driven by the embodiment's scripted expert."""
    spec = embodiment.spec.for_task(task)
    limit = step_limit or task.step_limit
    obs = embodiment.reset(task, layout, seed)
    expert = embodiment.expert()
    expert.reset()
    executor = Executor(embodiment, spec, horizon)
    chunks = rejected = interrupted = 0
    events: list[ControllerEvent] = []
    t0 = time.perf_counter()

    def stop(step: int) -> bool:
        return embodiment.progress().success or step >= limit

    while obs.step < limit and not embodiment.progress().success:
        rows = expert.plan(horizon)
        # The same JSON round trip a model's answer takes (6 decimals, as the scripted model sends).
        arguments = json.dumps({"actions": np.round(rows, 6).tolist(), "execution_note": expert.note[:MAX_NOTE_CHARS]})
        chunk = parse_act(arguments, spec, horizon, obs.step)
        if isinstance(chunk, InvalidActionReceipt):
            raise AssertionError(f"the expert produced an invalid chunk: {chunk.detail}")
        result = executor.execute(chunk, obs, max_steps=limit - obs.step, should_stop=stop)
        chunks += 1
        events.extend(result.receipt.controller_events or [])
        if result.interrupted:
            interrupted += 1
        if result.receipt.executed_steps == 0:
            rejected += 1
            if rejected >= max_rejections:
                break
        obs = result.observation
    return ExpertRollout(
        task=task.name, layout=layout, progress=embodiment.progress(), steps=obs.step, chunks=chunks,
        rejected=rejected, interrupted=interrupted, stage_history=embodiment.stage_history(), events=events,
        wall_s=time.perf_counter() - t0,
    )
