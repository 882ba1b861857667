# DependentGP, C = I: each agent on its own data
_target_: fleet_rl.models.DependentGP
coupling: independent
shared_correlation: true
fit_iterations: 100
noise_floor: 1.0e-06
# Cholesky jitter escalations (x10 from 1e-10 of the mean diagonal) before a factorisation (fit, posterior, FITC) raises
max_jitter_tries: 6
snr_max: 500.0
lengthscale_max: 100.0
# moment matching: FITC with num_inducing inducing inputs when n > sparse_threshold (null: always exact)
sparse_threshold: 300
num_inducing: 300
inducing_seed: 0
# ridge on the inducing kernel matrix, relative to each output's signal variance (0: plain FITC)
inducing_jitter: 1.0e-08
