# @package _global_
# Figure 3 "Target Only": the cart-pole target learns alone (its own samples only)
defaults:
  - override /env: cartpole
  - override /model: independent

experiment:
  name: target_only
  learners: [0]
  policies: shared
  data: own

