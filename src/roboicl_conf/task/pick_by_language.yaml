name: pick_by_language
embodiment: bimanual
