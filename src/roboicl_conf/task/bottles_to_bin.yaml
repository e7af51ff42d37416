name: bottles_to_bin
embodiment: bimanual
