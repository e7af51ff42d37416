name: stack
embodiment: franka
