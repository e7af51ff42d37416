"""Experiment tracking for RoboICL runs (MLflow), an optional built-in plugin (extra ``tracking``)."""
