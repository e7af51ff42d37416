# The test suite's small MuJoCo arm (tests/support/toy_arm.py), contributed by tests/support/toy_plugin.py.
name: toy_arm
default_task: reach
