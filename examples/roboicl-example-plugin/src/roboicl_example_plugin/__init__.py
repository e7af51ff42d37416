"""Example third-party RoboICL plugin."""
