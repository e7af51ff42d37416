# TRAIN demonstrations from RoboICL's own store (demo_store=...), recorded by the scripted expert on
# first use.
name: store
