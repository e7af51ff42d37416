name: cover_blocks
embodiment: bimanual
