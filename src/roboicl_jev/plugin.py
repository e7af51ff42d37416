"""Entry point of the ``jev`` plugin; importing it stays cheap (litellm loads only for ``jev_llm``)."""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.options import lazy

make_jev_gate = lazy("roboicl_jev.rules:JevGate")
make_jev_llm_gate = lazy("roboicl_jev.llm:JevLLMGate")


@hookimpl
def roboicl_register(registrar):
    registrar.gate("jev", make_jev_gate)
    registrar.gate("jev_llm", make_jev_llm_gate)
