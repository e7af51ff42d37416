"""Entry point of the ``litellm`` plugin; importing it must stay cheap (litellm loads on first use)."""

from __future__ import annotations

from roboicl_core import hookimpl
from roboicl_core.options import lazy

make_litellm_model = lazy("roboicl_litellm.backend:LiteLLMModel")


@hookimpl
def roboicl_register(registrar):
    registrar.model("litellm", make_litellm_model)


@hookimpl
def roboicl_config_searchpath():
    """``budget/litellm.yaml``: the finite spending defaults ``model=litellm`` selects (``optional budget: ${model}``)."""
    return ["pkg://roboicl_litellm.conf"]
