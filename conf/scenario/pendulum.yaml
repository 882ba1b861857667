# @package _global_
# The pendulum's settings where the paper is silent: its "regularized non-linear RBF network" as
# PILCO builds it, the mean of a GP through pseudo-inputs and pseudo-targets whose noise is the
# regulariser, with sigma_f and sigma_n trained too (policy.form=pseudo; docs/settings.md, "Pendulum policy").
policy:
  form: pseudo

fleet:   # a pendulum fleet (+experiment=fleet): pole masses around the paper's 1.0 kg
  spread_param: mass
  spread: [0.5, 2.5]
