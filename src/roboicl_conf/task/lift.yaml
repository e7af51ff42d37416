name: lift
embodiment: franka
