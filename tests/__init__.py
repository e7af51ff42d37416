"""RoboICL's test suite. A package so that pytest puts the repository root on ``sys.path`` and the
tests import their shared helpers as ``tests.support``."""
