# The test suite's small MuJoCo arm (tests/toy_arm.py), contributed by tests/toy_plugin.py.
name: toy_arm
default_task: reach
