# @package _global_
# Paper ablation: shot scaling K in {0,1,2,3} at H=15, J=B=5. As in the paper's five-block
# shot-scaling study, TRAIN windows come from the gripper-event heuristic with endpoint alignment
# (window_method=gripper_events), not the uniform rule of the main runs.
#   python -m roboicl_core -m experiment=shot_scaling
horizon: 15
blocks_per_demo: 5
memory_slots: 5
window_method: gripper_events
hydra:
  sweeper:
    params:
      shots: 0,1,2,3
