# @package _global_
# pilco-matlab's cart-pole scenario where the paper is silent (README, "Cart-pole settings"):
# pseudo-input policy with gSat squashing, PILCO's 150-iteration budget, unit line-search starts.
# Used by the three cart-pole experiments (and through them by the fleet agents' pre-training).
policy:
  form: pseudo
  squash: gsat

optim:
  iterations: 150   # PILCO's cart-pole budget
  unit_steps: true
