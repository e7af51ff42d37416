"""The core's own plugin: the built-in memory selectors and demonstration sources.

Registered through the ``roboicl`` entry-point group exactly like a third-party plugin.
"""

from __future__ import annotations

from .hookspecs import hookimpl


@hookimpl
def roboicl_register_memory_selectors(register):
    from . import memory

    for name, factory in memory.SELECTORS.items():
        register(name, factory)


@hookimpl
def roboicl_register_demo_sources(register):
    from . import demo_store

    for name, factory in demo_store.SOURCES.items():
        register(name, factory)


@hookimpl
def roboicl_register_gates(register):
    from . import gates

    register("none", gates.NoGate)
