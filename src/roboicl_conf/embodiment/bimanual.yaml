# RoboDojo-like pair of 6-DoF ViperX 300s arms (gym-aloha assets) in MuJoCo: three 640x480 cameras
# (left wrist | head | right wrist), 25 Hz joint-position control through the core IK, eight tasks.
name: bimanual
default_task: pick_by_language
render: true          # false: observations without camera images (state only)
ik_iterations: 20     # most damped-least-squares iterations per control step (stops at 0.1 mm / 1 mrad)
