"""The litellm plugin's Hydra config groups (``pkg://roboicl_litellm.conf``): its spending defaults."""
