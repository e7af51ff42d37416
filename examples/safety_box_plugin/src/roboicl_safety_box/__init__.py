"""An example RoboICL safety plugin: a veto on chunks whose end-effector targets leave a box."""

from .plugin import ENV_BOX, ENV_EMBODIMENTS, SafetyBox, active_box, configure

__all__ = ["ENV_BOX", "ENV_EMBODIMENTS", "SafetyBox", "active_box", "configure"]
