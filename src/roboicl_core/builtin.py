"""The core's own plugin: the built-in memory selectors and demonstration sources.

Registered through the ``roboicl`` entry-point group exactly like a third-party plugin.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .hookspecs import hookimpl

if TYPE_CHECKING:
    from .contracts import Registrar


@hookimpl
def roboicl_register(registrar: Registrar) -> None:
    from . import demo_store, gates, memory

    for name, factory in memory.SELECTORS.items():
        registrar.memory(name, factory)
    for name, factory in demo_store.SOURCES.items():
        registrar.demo_source(name, factory)
    registrar.gate("none", gates.NoGate)
