"""RoboICL: a frozen multimodal model as a robot policy, by in-context learning.

The core holds the contracts (``types``, ``contracts``), the grammar, memory, demonstrations,
requests, execution and the episode loop. Simulators and providers live in plugins.
"""

import os as _os

# litellm aborts short processes and reaches for the network unless this is set before its import.
_os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from .hookspecs import hookimpl  # noqa: E402


def _path_segment(value: object) -> str:
    """A config value as one directory name: a model name or URL's slashes would nest folders."""
    return str(value).replace("/", "_")


def _register_resolvers() -> None:
    # Registered on import so every process that runs a job (joblib and Ray workers too) has it.
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("roboicl_path", _path_segment, replace=True)


_register_resolvers()

__version__ = "0.1.0"
__all__ = ["hookimpl", "__version__"]
