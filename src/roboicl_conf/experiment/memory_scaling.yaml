# @package _global_
# Paper ablation: zero-shot memory scaling, B in {5, 15, 25}.
#   python -m roboicl_core -m experiment=memory_scaling
shots: 0
hydra:
  sweeper:
    params:
      memory_slots: 5,15,25
