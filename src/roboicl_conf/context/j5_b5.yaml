# @package _global_
# Context allocation: J=5 demonstration blocks, B=5 LIVE slots.
blocks_per_demo: 5
memory_slots: 5
