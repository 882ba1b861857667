# RBF-network policy with sine squashing (the paper: 10 basis functions)
_target_: fleet_rl.pilco.loop.make_policy
num_basis: 10
squash: sin    # or gsat (pilco-matlab's)
form: weights  # or congp: pilco-matlab's pseudo-targets (sigma_f, sigma_n fixed); pseudo: those trained too
trig_lengthscale: 1.0  # initial length-scale of the sin/cos inputs (the others start at 1; pilco-matlab: 0.7)
noisy_input: false     # plan with half the GP's noise variance added to the state the policy sees (pilco-matlab)
