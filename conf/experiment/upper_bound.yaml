# @package _global_
# Figure 1 "Upper Bound": two identical pendulums (1.0 kg), one pooled process, one shared policy
defaults:
  - override /env: pendulum
  - override /model: pooled

experiment:
  name: upper_bound
  learners: [0, 1]
  policies: shared
  data: all

env:
  agents:
    - mass: 1.0
    - mass: 1.0
