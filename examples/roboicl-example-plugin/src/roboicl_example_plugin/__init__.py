"""Example third-party RoboICL plugin: the ``gripper_events`` memory selector and the ``example_arm`` robot."""
