# @package _global_
# Context allocation: J=16 demonstration blocks, B=8 LIVE slots.
blocks_per_demo: 16
memory_slots: 8
