"""Built-in plugin: the robosuite 1.5.2 Franka Panda embodiment and its tasks."""
