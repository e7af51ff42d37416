# @package _global_
# Context allocation: J=22 demonstration blocks, B=2 LIVE slots.
blocks_per_demo: 22
memory_slots: 2
