# @package _global_
# Figure 1 "Dependent GPs": pendulums of 1.0 and 1.5 kg, C learned, one policy per agent, each
# optimised through its own agent's process
defaults:
  - override /env: pendulum
  - override /model: dependent

experiment:
  name: dependent_gp
  learners: [0, 1]
  policies: per_agent
  data: all
