# @package _global_
# pilco-matlab's cart-pole scenario where the paper is silent (docs/settings.md, "Cart-pole"):
# its congp policy with gSat squashing, sin/cos length-scales starting at 0.7 and the policy
# planned on noisy inputs (propagate.m), and its minimize.m BFGS with 150 line searches.
# Used by the three cart-pole experiments (and through them by the fleet agents' pre-training).
policy:
  form: congp
  squash: gsat
  trig_lengthscale: 0.7
  noisy_input: true

optim:
  method: minimize
  iterations: 150   # PILCO's cart-pole budget (line searches)

fleet:   # a cart-pole fleet (+experiment=fleet env=cartpole): pole lengths as in the paper's Table 1
  spread_param: pole_length
  spread: [0.3, 0.7]
