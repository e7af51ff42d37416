"""Headless rendering for every test of this plugin (must be set before mujoco is imported)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")
