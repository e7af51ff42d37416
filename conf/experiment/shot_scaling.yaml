# @package _global_
# Paper ablation: shot scaling K in {0,1,2,3} at H=15, J=B=5.
#   python -m roboicl_core -m experiment=shot_scaling
horizon: 15
blocks_per_demo: 5
memory_slots: 5
hydra:
  sweeper:
    params:
      shots: 0,1,2,3
