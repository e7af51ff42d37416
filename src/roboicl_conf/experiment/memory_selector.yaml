# @package _global_
# Paper ablation: anchored memory vs first + recent at K=1, J=B=12, plus anchored_append (the same
# anchors with an append-only tail that compacts when the image cap requires it).
#   python -m roboicl_core -m experiment=memory_selector
shots: 1
blocks_per_demo: 12
memory_slots: 12
hydra:
  sweeper:
    params:
      memory: anchored,first_recent,anchored_append
