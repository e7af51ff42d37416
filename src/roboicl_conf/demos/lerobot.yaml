# TRAIN demonstrations from a LeRobot dataset folder (codebase_version v2.0, v2.1 or v3.0):
#   python -m roboicl_core embodiment=franka shots=3 demos=lerobot demos.path=exports/franka/lift-lerobot
name: lerobot
path: ???               # the dataset folder (with meta/info.json)
cameras: null           # {camera: feature}; null: observation.images.<camera>
arms: null              # per arm column selectors; null: the column map a RoboICL export wrote
flip_images: false
