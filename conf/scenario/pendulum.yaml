# @package _global_
# The pendulum's settings where the paper is silent: its "regularized non-linear RBF network" as
# PILCO builds it, the mean of a GP through pseudo-inputs and pseudo-targets whose noise is the
# regulariser, with sigma_f and sigma_n trained too (policy.form=pseudo; docs/settings.md, "Pendulum policy").
policy:
  form: pseudo
