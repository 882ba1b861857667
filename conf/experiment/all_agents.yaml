# @package _global_
# Figure 3 "All Agents": one pooled process over the target's and all four fleet agents' samples
# (the fleet agents' samples come from their own cached target-only PILCO runs)
defaults:
  - override /env: cartpole
  - override /model: pooled

experiment:
  name: all_agents
  learners: [0]
  policies: shared
  data: all

