# @package _global_
# Figure 3 "Dependent GPs": at each episode a dependent GP over all five agents finds the fleet
# agent most correlated with the target; the target then learns from its samples plus that agent's
defaults:
  - override /env: cartpole
  - override /model: dependent

experiment:
  name: most_similar
  learners: [0]
  policies: shared
  data: most_similar

