# robosuite 1.5.2 Panda: one 7-DoF arm, wrist + third-person camera, joint-position control via our IK.
name: franka
default_task: lift
