# memory=gripper_events: anchors where the gripper command changed, plus the latest interaction.
name: gripper_events
threshold: 0.5
