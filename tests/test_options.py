"""A plugin's options come from its factory's signature: one checker, by name and by type, no hand-written lists."""

from __future__ import annotations

import inspect
import sys
from collections.abc import Mapping, Sequence
from typing import Literal

import pytest

from roboicl_core.options import Checked, OptionError, accepted, check_options, conform, lazy


class Takes:
    def __init__(self, speed: float = 1.0, *, colour: str = "red") -> None:
        self.speed, self.colour = speed, colour


def anything(**kwargs):
    return kwargs


def test_options_are_read_from_the_signature():
    assert list(accepted(Takes)) == ["speed", "colour"]
    assert accepted(anything) is None  # takes anything: nothing to check against
    check_options("model", "takes", Takes, {"speed": 2.0})
    with pytest.raises(OptionError, match=r"model=takes takes no option spede\. Known options: speed=1\.0, "
                                          r"colour='red'\. Remove model\.spede"):
        check_options("model", "takes", Takes, {"spede": 2.0})
    check_options("model", "any", anything, {"whatever": 1})


class Typed:
    def __init__(self, ramp: bool = False, width: int = 640, gain: float = 1.0, label: str = "a",
                 limit: int | None = None, mode: Literal["fast", "slow"] = "fast",
                 arms: Sequence[str] = ("left",), cameras: Mapping[str, str] | None = None,
                 pair: tuple[float, float] = (0.0, 0.0)) -> None:
        self.options = dict(ramp=ramp, width=width, gain=gain, label=label, limit=limit, mode=mode, arms=arms,
                            cameras=cameras, pair=pair)


@pytest.mark.parametrize("key,value,declared", [
    ("ramp", "maybe", "ramp: bool"),  # bool("maybe") would be True
    ("ramp", 1, "ramp: bool"),
    ("width", "abc", "width: int"),
    ("width", 2.5, "width: int"),
    ("width", True, "width: int"),
    ("gain", "fast", "gain: float"),
    ("limit", "none", "limit: int | None"),
    ("mode", "medium", "mode: Literal['fast', 'slow']"),
    ("arms", "left", "arms: collections.abc.Sequence[str]"),
    ("cameras", ["x"], "cameras: collections.abc.Mapping[str, str] | None"),
    ("pair", [1.0], "pair: tuple[float, float]"),
])
def test_a_value_of_the_wrong_type_is_refused_naming_the_declared_type_and_its_file(key, value, declared):
    with pytest.raises(OptionError) as err:
        conform("embodiment", "arm", Typed, {key: value})
    text = str(err.value)
    assert f"embodiment.{key}={value!r} is not valid: embodiment=arm declares {declared}" in text
    assert "(Typed in " in text and text.split("(Typed in ")[1].startswith(("tests/test_options.py", "/"))


def test_values_are_converted_as_their_declared_type_takes_them():
    out = conform("embodiment", "arm", Typed, {"gain": 2, "label": 7, "limit": None, "mode": "slow",
                                               "arms": ["left", "right"], "cameras": {"wrist": "w"},
                                               "pair": [1, 2], "width": 320, "ramp": True})
    assert out == {"gain": 2.0, "label": "7", "limit": None, "mode": "slow", "arms": ["left", "right"],
                   "cameras": {"wrist": "w"}, "pair": (1.0, 2.0), "width": 320, "ramp": True}
    assert type(out["gain"]) is float and type(out["width"]) is int


def test_a_checked_factory_checks_every_call_and_names_its_plugin_for_a_plain_value_error():
    class Refuses:
        def __init__(self, rate: float = 1.0) -> None:
            if rate <= 0:
                raise ValueError("rate must be > 0")

    make = Checked("gate", "refuses", Refuses)
    assert inspect.signature(make) == inspect.signature(Refuses)
    with pytest.raises(OptionError, match="gate=refuses takes no option rat"):
        make(rat=1.0)
    with pytest.raises(OptionError, match=r"gate\.rate='x' is not valid"):
        make(rate="x")
    with pytest.raises(OptionError, match=r"gate=refuses: rate must be > 0 \(raised by .*Refuses in .*test_options\.py\)"):
        make(rate=-1.0)


def test_a_lazy_factory_imports_its_target_on_first_use_and_has_its_signature():
    factory = lazy("json.decoder:JSONDecoder")
    assert factory.__module__ == __name__  # it belongs to the module that declared it
    assert factory._resolved is None  # nothing imported when the plugin registers it
    assert inspect.signature(factory) == inspect.signature(sys.modules["json"].JSONDecoder)
    assert factory(strict=False).strict is False
    with pytest.raises(OptionError, match="model=json takes no option strikt. Known options: "):
        Checked("model", "json", factory)(strikt=False)  # the registry hands factories out checked
    with pytest.raises(ValueError, match="package.module:Name"):
        lazy("json.decoder")


def test_builtin_plugins_declare_their_options_through_their_constructors():
    from roboicl_core import plugins

    registry = plugins.registry()
    assert "render" in accepted(registry.get("embodiment", "bimanual"))
    assert "width" in accepted(registry.get("embodiment", "franka"))
    assert list(accepted(registry.get("memory", "anchored_append"))) == ["tail", "gap_chunks"]
    assert list(accepted(registry.get("memory", "anchored"))) == ["gap_chunks"]  # every selector's gap listing
    assert "noise_m" in accepted(registry.get("model", "scripted"))
    assert "threshold" in accepted(registry.get("gate", "jev"))
