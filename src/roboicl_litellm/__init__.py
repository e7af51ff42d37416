"""Built-in plugin: ``model=litellm``, any litellm model string as the policy (lazy litellm import)."""
