# @package _global_
# Paper ablation: context allocation (J, B) at K=1, same image budget (48).
#   python -m roboicl_core -m experiment=context_allocation
shots: 1
hydra:
  sweeper:
    params:
      context: j8_b16,j12_b12,j16_b8,j22_b2
