"""Third-party RoboICL plugin: the ``fivedof`` 5-joint arm, its ``lift_block`` task and the ``small_steps`` gate."""
