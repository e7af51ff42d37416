name: build_tower
embodiment: bimanual
