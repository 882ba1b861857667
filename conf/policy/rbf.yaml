# RBF-network policy with sine squashing (the paper: 10 basis functions)
_target_: fleet_rl.pilco.loop.make_policy
num_basis: 10
squash: sin    # or gsat (pilco-matlab's)
form: weights  # or pseudo: pilco-matlab's pseudo-targets and GP hyperparameters (congp)
