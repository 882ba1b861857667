# @package _global_
# one dependent GP over every member, its [N, N] correlation C learned by marginal likelihood
fleet:
  strategy: dependent
experiment:
  data: all
model:
  coupling: dependent
