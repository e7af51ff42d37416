name: pick_place_can
embodiment: franka
