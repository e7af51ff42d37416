"""Entry point of the ``litellm`` plugin; importing it must stay cheap (litellm loads on first use)."""

from __future__ import annotations

from roboicl_core import hookimpl


def make_litellm_model(**config):
    from .backend import LiteLLMModel

    return LiteLLMModel(**config)


@hookimpl
def roboicl_register_models(register):
    register("litellm", make_litellm_model)
