# @package _global_
# Figure 2: agent 0 at 1.0 kg, agent 1's pole mass over mass_grid; each value is run like
# dependent_gp and the learned C[0, 1] is recorded per episode (correlations.csv)
defaults:
  - override /env: pendulum
  - override /model: dependent

experiment:
  name: correlation_sweep
  learners: [0, 1]
  policies: per_agent
  data: all
  sweep_agent: 1
  sweep_param: mass

mass_grid: [0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.5]
