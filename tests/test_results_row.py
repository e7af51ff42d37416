"""The one declaration of the results row (``roboicl_core.results``) and of the action-row column names."""

from __future__ import annotations

from dataclasses import fields

import pytest

from roboicl_core.results import (
    CSV_COLUMNS,
    METRIC_COLUMNS,
    PARAM_COLUMNS,
    REQUESTED_KEYS,
    RESOLVED_KEYS,
    TABLE_COLUMNS,
    ResultsRow,
)
from roboicl_core.types import ARM_ACTION_COLUMNS, ARM_ACTION_WIDTH, ArmSpec, CameraSpec, EmbodimentSpec


def _row(**requested: object) -> ResultsRow:
    values: dict[str, object] = {f.name: f.name for f in fields(ResultsRow)}
    values["requested"] = requested
    return ResultsRow(**values)


def test_results_csv_keeps_its_column_order():
    assert list(CSV_COLUMNS) == [
        "task", "category", "layout", "seed", "shots", "blocks_per_demo", "memory_slots", "memory",
        "gate", "model", "privileged", "score", "success", "steps", "step_limit", "horizon", "plan_rows",
        "window_method", "demonstrations", "blocks_per_demo_requested", "memory_slots_requested",
        "horizon_requested", "plan_rows_requested", "window_method_requested", "ended_by", "budget_limit",
        "model_calls", "executed_chunks", "rejected_calls", "safety_holds", "tokens_in", "tokens_cached",
        "tokens_out", "tokens_estimated", "cache_hit_rate", "cost_usd", "api_seconds", "wall_seconds",
        "max_images_per_request", "prefix_checks", "prefix_breaks", "stages",
    ]


def test_a_row_holds_its_fields_in_order_with_the_requested_settings_after_the_demonstrations():
    row = _row(window_method_requested="uniform", horizon_requested=None)
    keys = list(row.as_json())
    at = keys.index("demonstrations")
    assert keys[at + 1:at + 3] == ["horizon_requested", "window_method_requested"]
    assert row.as_json()["horizon_requested"] is None
    assert [k for k in keys if not k.endswith("_requested")] == [f.name for f in fields(ResultsRow) if f.name != "requested"]


def test_a_requested_key_the_row_does_not_declare_is_refused():
    with pytest.raises(ValueError, match="shots_requested"):
        _row(shots_requested=3)


def test_every_listed_column_is_a_row_key():
    keys = set(_row(**dict.fromkeys(REQUESTED_KEYS)).as_json())
    for listed in (CSV_COLUMNS, METRIC_COLUMNS, PARAM_COLUMNS, TABLE_COLUMNS, RESOLVED_KEYS):
        assert set(listed) <= keys
    assert RESOLVED_KEYS == ("shots", "blocks_per_demo", "memory_slots", "horizon", "plan_rows", "window_method",
                             "demonstrations")


def test_action_columns_name_each_arm_block_from_one_list():
    arm = ArmSpec("arm", ("j1",), "tip")
    one = EmbodimentSpec("one", "", (arm,), (CameraSpec("c"),))
    two = EmbodimentSpec("two", "", (ArmSpec("left", ("j1",), "tip"), ArmSpec("right", ("j1",), "tip")),
                         (CameraSpec("c"),))
    assert one.action_columns() == ("dx", "dy", "dz", "rx", "ry", "rz", "gripper") == ARM_ACTION_COLUMNS
    assert len(ARM_ACTION_COLUMNS) == ARM_ACTION_WIDTH
    assert two.action_columns()[ARM_ACTION_WIDTH:ARM_ACTION_WIDTH + 2] == ("right.dx", "right.dy")
    assert len(two.action_columns()) == two.action_dim
