"""Built-in plugin: ``model=litellm``, any litellm model string as the policy (lazy litellm import)."""

from .faults import ProviderConfigError, ProviderError

__all__ = ["ProviderConfigError", "ProviderError"]
