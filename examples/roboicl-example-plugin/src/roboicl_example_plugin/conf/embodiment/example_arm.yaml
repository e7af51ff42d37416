# The example plugin's robot: one 6-DoF MuJoCo arm with a parallel gripper and one camera (d_a=7),
# 25 Hz joint-position control through the core IK. Options are passed to the factory
# (roboicl_example_plugin.arm_plugin.make_example_arm); override any with embodiment.<key>=...
name: example_arm
default_task: place_cube
width: 640            # camera image size in pixels
height: 480
render: true          # false: observations without camera images (state only)
ik_iterations: 3      # damped-least-squares iterations per control step
