name: nut_assembly_square
embodiment: franka
