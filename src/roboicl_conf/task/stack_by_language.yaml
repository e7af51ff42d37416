name: stack_by_language
embodiment: bimanual
