import pytest

from roboicl_core.horizon import horizon_for, resolve_horizon


@pytest.mark.parametrize(
    "step_limit, horizon",
    [(1, 5), (400, 5), (401, 10), (700, 10), (701, 15), (1100, 15), (1101, 20), (1600, 20),
     (1601, 25), (10_000, 25)],
)
def test_horizon_table_boundaries(step_limit, horizon):
    assert horizon_for(step_limit) == horizon


def test_auto_and_none_derive_from_step_limit():
    assert resolve_horizon("auto", 700) == 10
    assert resolve_horizon(" AUTO ", 300) == 5
    assert resolve_horizon(None, 1200) == 20


def test_integer_setting_is_used_as_is():
    assert resolve_horizon(7, 300) == 7
    assert resolve_horizon("12", 300) == 12  # Hydra may hand over a string from the command line
    assert resolve_horizon(1, 10_000) == 1


@pytest.mark.parametrize("bad", [0, -3, "fast", True, 2.5, [5]])
def test_bad_settings_raise_with_the_fix(bad):
    with pytest.raises(ValueError, match="horizon"):
        resolve_horizon(bad, 300)
