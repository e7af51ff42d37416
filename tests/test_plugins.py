"""The plugin system: built-ins through the entry-point group, third parties, broken plugins."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from roboicl_core import hookspecs, plugins
from roboicl_core.plugins import PluginWarning, UnknownPluginError
from tests.support import EXAMPLE_PLUGIN, REPO


def test_builtins_are_registered_through_the_entry_point_group():
    reg = plugins.registry()
    assert {"anchored", "first_recent", "full", "none"} <= set(reg.names("memory"))
    assert "scripted" in reg.names("model")
    assert "franka" in reg.names("embodiment")
    assert "none" in reg.names("gate")
    info = {p.name: p for p in plugins.manager().info()}
    assert info["core"].builtin and info["core"].distribution == "roboicl"
    assert "roboicl_register" in info["core"].hooks


def test_every_hookspec_has_a_one_line_docstring():
    specs = [getattr(hookspecs, n) for n in dir(hookspecs) if n.startswith("roboicl_")]
    assert len(specs) >= 7  # register, config_searchpath, before_act and the four observers
    for spec in specs:
        doc = (spec.__doc__ or "").strip()
        assert doc and "\n" not in doc, spec.__name__


def test_unknown_names_list_the_known_ones():
    with pytest.raises(UnknownPluginError) as err:
        plugins.registry().get("memory", "nope")
    msg = str(err.value)
    assert "nope" in msg and "anchored" in msg and "first_recent" in msg
    with pytest.raises(UnknownPluginError, match="known tasks: .*lift"):
        plugins.registry().task("franka", "nope")


def test_third_party_plugin_is_discovered(third_party):
    third_party("roboicl-example-plugin", {"example": "roboicl_example_plugin.plugin"},
                EXAMPLE_PLUGIN / "src")
    reg = plugins.registry()
    assert "gripper_events" in reg.names("memory")
    info = {p.name: p for p in plugins.manager().info()}
    assert not info["example"].builtin
    assert info["example"].registers == {"memory": ["gripper_events"]}
    assert not any("roboicl_example_plugin" in p for p in plugins.config_searchpaths())  # no config files
    from roboicl_core.config_nodes import node_for

    assert node_for("memory", "gripper_events", reg.entries["memory"]["gripper_events"].obj) == {
        "name": "gripper_events", "threshold": 0.5}  # its group option, made from the constructor


def test_autoload_can_be_disabled(third_party, monkeypatch):
    third_party("roboicl-example-plugin", {"example": "roboicl_example_plugin.plugin"},
                EXAMPLE_PLUGIN / "src")
    monkeypatch.setenv("ROBOICL_DISABLE_PLUGIN_AUTOLOAD", "1")
    plugins.reload()
    assert "gripper_events" not in plugins.registry().names("memory")
    assert "anchored" in plugins.registry().names("memory")


def test_broken_plugin_warns_and_discovery_goes_on(third_party, tmp_path):
    with pytest.warns(PluginWarning, match="failed to load"):
        third_party("roboicl-broken", {"broken": "module_that_does_not_exist_xyz"})
    assert "anchored" in plugins.registry().names("memory")


def test_misspelled_hook_is_reported(third_party, tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "typo_plugin.py").write_text(textwrap.dedent('''
        from roboicl_core import hookimpl
        @hookimpl
        def roboicl_register_memory_selectorz(register):
            register("typo", object)
    '''))
    with pytest.warns(PluginWarning, match="unknown hooks roboicl_register_memory_selectorz"):
        third_party("roboicl-typo", {"typo": "typo_plugin"}, src)
    assert "typo" not in plugins.registry().names("memory")


def test_plugins_command_lists_plugins():
    out = subprocess.run([sys.executable, "-m", "roboicl_core", "plugins"], capture_output=True,
                         text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "core" in out.stdout and "franka" in out.stdout and "memory: anchored" in out.stdout
    assert "0.1.0" in out.stdout


def test_hook_contexts_are_frozen_and_read_only_by_attribute():
    import dataclasses

    from roboicl_core.contracts import EpisodeContext

    ctx = EpisodeContext(task="lift", layout=2, seed=0, run_dir="/r", key="lift-layout2-k0-seed0")
    assert ctx.layout == 2
    assert not any(hasattr(ctx, face) for face in ("__getitem__", "get", "keys"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctx.layout = 3


def test_the_first_plugin_that_vetoes_decides(third_party):
    from roboicl_core import hookimpl, plugins

    calls = []

    class Passes:
        @hookimpl
        def roboicl_before_act(self, chunk, context):
            calls.append("passes")
            return None

    class Vetoes:
        @hookimpl
        def roboicl_before_act(self, chunk, context):
            calls.append("vetoes")
            return "too close to the table"

    manager = plugins.manager()
    for plugin in (Vetoes(), Passes()):
        manager.pm.register(plugin)
    try:
        assert plugins.hook().roboicl_before_act(chunk=None, context=None) == "too close to the table"
    finally:
        plugins.reload()
    assert calls[-1] == "vetoes"  # pluggy calls later registrations first; the veto stops the chain


def test_the_registrar_takes_a_name_and_a_factory_and_each_plugin_gets_its_own_entries():
    from functools import partial

    import pluggy

    from roboicl_core import hookimpl, hookspecs
    from roboicl_core.contracts import Registrar
    from roboicl_core.plugins import Registry, fill_registry
    from roboicl_core.types import TaskSpec

    class Selector:
        name = "carried"

    registry = Registry()
    registrar = Registrar(partial(registry.add, plugin="mine"))
    registrar.gate("named", object)
    with pytest.raises(TypeError, match=r"registrar\.memory\(name, factory\): the name must be a non-empty str"):
        registrar.memory(Selector, Selector)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"the factory must be callable"):
        registrar.model("m", object())  # type: ignore[arg-type]
    assert registry.names("memory") == [] and registry.entries["gate"]["named"].obj is object

    class First:
        @hookimpl
        def roboicl_register(self, registrar):
            registrar.memory("first", Selector)
            registrar.task(TaskSpec(name="t", embodiment="e", category="Open", instruction="do it", description="",
                                    stages=(), step_limit=10))

    class Second:
        @hookimpl
        def roboicl_register(self, registrar):
            registrar.memory("second", Selector)

    pm = pluggy.PluginManager("roboicl")
    pm.add_hookspecs(hookspecs)
    pm.register(First(), name="one")
    pm.register(Second(), name="two")
    both = Registry()
    fill_registry(pm, both)
    assert both.entries["memory"]["first"].obj is Selector and both.entries["memory"]["second"].obj is Selector
    assert both.task("e", "t").step_limit == 10
    assert {n: r.plugin for n, r in both.entries["memory"].items()} == {"first": "one", "second": "two"}
    assert both.entries["task"]["e/t"].plugin == "one"
