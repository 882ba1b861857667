# @package _global_
# A whole fleet learning at once: fleet.size members, every one of them a learner with its own
# policy, optimised through its own process; episode 0 is random, then each member runs its policy
# once per episode. On the pendulum the members' pole masses run evenly from 0.5 to 2.5 kg; on the
# cart-pole (env=cartpole) their pole lengths from 0.3 to 0.7 m (the spread of the paper's Table 1;
# the scenario group sets it). The last member is deliberately dissimilar (the environment's default
# pole, its torque reversed). How members share samples is the strategy group: independent, pooled,
# dependent, top_k, guarded or guarded_returns (strategy=NAME); when they join is fleet.arrival
# (together, newcomers or staggered).
defaults:
  - /strategy: dependent
  - override /env: pendulum

model:
  fit_subset: 1000   # hyperparameters fitted on at most 1000 samples, shared equally by the members
  num_inducing: 150  # FITC's inducing inputs above 300 samples: a third of the rollout cost of 300 (docs/usage.md)

experiment:
  name: fleet
  learners: null
  policies: per_agent

fleet:
  size: 8
  dissimilar: {actuation: -1.0}   # the environment's default pole (pendulum: 1.0 kg), torque reversed
