"""Group options are made from the registered factories' signatures, without importing what they build."""

from __future__ import annotations

import subprocess
import sys

import pytest

from roboicl_core import plugins
from roboicl_core.config_nodes import GIVEN, _Unknown, node_for, parameter_docs, parameters, static_parameters
from roboicl_core.options import lazy


def _every_factory():
    registry = plugins.registry()
    return [(kind, name, registry.entries[kind][name].obj) for kind in GIVEN for name in registry.names(kind)]


@pytest.mark.parametrize("kind,name,factory", _every_factory(), ids=lambda x: x if isinstance(x, str) else "")
def test_a_lazy_factorys_parameters_read_from_its_source_are_its_signatures(kind, name, factory):
    if not isinstance(factory, lazy):
        pytest.skip("not lazy: read through inspect")
    static = static_parameters(factory.target)
    resolved = lazy(factory.target)  # a fresh one, resolved: what inspect.signature reads
    resolved.resolve()
    assert node_for(kind, name, factory) == node_for(kind, name, resolved)
    assert set(static) == set(parameters(resolved))


def test_every_option_of_a_builtin_factory_has_its_line_in_the_docstring():
    for kind, name, factory in _every_factory():
        node = node_for(kind, name, factory) or {}
        missing = set(node) - {"name", "backend"} - set(parameter_docs(factory))
        assert not missing, f"{kind}={name}: no Options: line for {sorted(missing)}"


def test_composing_the_config_imports_no_simulator_and_no_provider_sdk():
    code = ("import sys; from hydra_plugins.roboicl_searchpath import register; register(); "
            "from hydra import compose, initialize_config_module\n"
            "with initialize_config_module('roboicl_conf', version_base='1.3'):\n"
            "    cfg = compose('config', overrides=['embodiment=bimanual', 'model=litellm', 'gate=jev'])\n"
            "print(cfg.embodiment.ik_iterations, cfg.model.name, cfg.gate.threshold)\n"
            "print(sorted(m for m in ('mujoco', 'robosuite', 'pinocchio', 'litellm') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["20 openai/gpt-4.1-mini 0.7", "[]"], out.stdout + out.stderr


def test_a_default_the_source_cannot_tell_is_read_by_importing(tmp_path, monkeypatch):
    (tmp_path / "odd_plugin.py").write_text(
        "import math\nLIMIT = 3\n"
        "class Arm:\n    def __init__(self, width: int = 64, limit: int = LIMIT, pi: float = math.pi * 2) -> None:\n"
        "        pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(_Unknown):
        static_parameters("odd_plugin:Arm")  # math.pi * 2 is an expression
    assert node_for("embodiment", "odd", lazy("odd_plugin:Arm")) == {"name": "odd", "width": 64, "limit": 3,
                                                                    "pi": pytest.approx(6.283185307179586)}
