name: handover_to_bin
embodiment: bimanual
