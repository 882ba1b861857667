# @package _global_
# Figure 1 "Naive Approach": pendulums of 1.0 and 1.5 kg, one pooled process, one shared policy
defaults:
  - override /env: pendulum
  - override /model: pooled

experiment:
  name: naive
  learners: [0, 1]
  policies: shared
  data: all
