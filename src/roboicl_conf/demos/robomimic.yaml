# TRAIN demonstrations from a robomimic HDF5 file (robosuite's obs keys by default):
#   python -m roboicl_core embodiment=franka shots=3 demos=robomimic demos.path=~/data/lift/ph/image.hdf5
name: robomimic
path: ???               # the .hdf5 file
cameras: null           # {camera: obs key}; null: obs/<camera>_image
arms: null              # per arm {ee_position: obs/..., joints: ..., gripper: ...}; null: robosuite's keys
targets: auto           # auto | absolute | next_observation
flip_images: true       # robosuite stores frames upside down
filter_key: null        # a mask/ filter key (e.g. train)
