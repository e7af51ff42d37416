name: insert_peg
embodiment: bimanual
