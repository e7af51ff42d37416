name: swap_blocks
embodiment: bimanual
