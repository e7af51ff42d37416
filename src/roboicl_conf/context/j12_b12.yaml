# @package _global_
# Context allocation: J=12 demonstration blocks, B=12 LIVE slots.
blocks_per_demo: 12
memory_slots: 12
