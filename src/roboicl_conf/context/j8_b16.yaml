# @package _global_
# Context allocation: J=8 demonstration blocks, B=16 LIVE slots.
blocks_per_demo: 8
memory_slots: 16
