name: door
embodiment: franka
