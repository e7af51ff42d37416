"""Built-in plugin: offline model backends (the scripted privileged expert, replay)."""
