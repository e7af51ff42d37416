"""RoboICL: a frozen multimodal model as a robot policy, by in-context learning.

The core holds the contracts (``types``, ``contracts``), the grammar, memory, demonstrations,
requests, execution and the episode loop. Simulators and providers live in plugins.
"""

import os as _os

# litellm aborts short processes and reaches for the network unless this is set before its import.
_os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from .hookspecs import hookimpl  # noqa: E402

__version__ = "0.1.0"
__all__ = ["hookimpl", "__version__"]
