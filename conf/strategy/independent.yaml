# @package _global_
# every member learns alone: its own GP (its own hyperparameters; C = I across members)
fleet:
  strategy: independent
experiment:
  data: own
model:
  coupling: independent
