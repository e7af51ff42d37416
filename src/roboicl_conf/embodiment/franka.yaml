# robosuite 1.5.2 Panda: one 7-DoF arm, wrist + third-person camera, joint-position control via our IK.
name: franka
default_task: lift
width: 640            # per-camera render size; the core joins the two views into one mosaic
height: 480
kp: 1000.0            # joint-position gain (robosuite's usual 300 lags 17/12/8 mm after 1/2/3 steps)
damping_ratio: 1.0
ik_iterations: 20     # most damped-least-squares iterations per control step (stops at 0.1 mm / 1 mrad)
settle_steps: 8       # control steps after each reset so that dropped objects come to rest
parallel_views: null  # the second camera on its own thread and GL context (37-41 ms for both views, not
                      # ~50; +0.7 s a build, +250 MB): null = when the episode has two cores to itself
