# @package _global_
# one process for the whole fleet: every member's samples in one GP (C = all-ones)
fleet:
  strategy: pooled
experiment:
  data: all
model:
  coupling: pooled
