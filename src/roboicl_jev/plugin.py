"""Entry point of the ``jev`` plugin; importing it stays cheap (litellm loads only for ``jev_llm``)."""

from __future__ import annotations

from roboicl_core import hookimpl


def make_jev_gate(**options):
    from .rules import JevGate

    return JevGate(**options)


def make_jev_llm_gate(**options):
    from .llm import JevLLMGate

    return JevLLMGate(**options)


@hookimpl
def roboicl_register_gates(register):
    register("jev", make_jev_gate)
    register("jev_llm", make_jev_llm_gate)
