# @package _global_
# Paper §4.4 / Tables 3 and 7: pure replanning vs Jev-gated action reuse on two bimanual tasks.
# Both conditions predict 20 rows per call and execute 5 per segment; 25 LIVE slots, zero shot.
# The scripted model's noise and latency stand in for an imperfect, slow VLM.
#   python -m roboicl_core -m experiment=jev_gate
#   python benchmarks/bench_gate.py          # the same comparison, printed as the paper's tables
defaults:
  - override /embodiment: bimanual
  - override /model: scripted
tasks: [pick_by_language, stack_by_language]
shots: 0
memory_slots: 25
horizon: 5
plan_rows: 20
max_reused_segments: 1  # the paper's protocol: the gate may approve one further segment per plan
layouts: 5
video: false
model:                  # an imperfect, slow policy: per-row noise, a constant drift, thinking time
  noise_m: 0.006
  noise_kind: row       # jitter on every row, the setting the gate's figures were measured with
  drift_m: 0.002
  latency_s: 0.5
hydra:
  sweeper:
    params:
      gate: none,jev
