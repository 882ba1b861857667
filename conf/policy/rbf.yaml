# RBF-network policy (fleet_rl.experiments.config.PolicyConfig): num_basis (default 10, the paper's), sine squashing;
# form: weights, or congp (pilco-matlab's pseudo-targets, sigma_f and sigma_n fixed), or pseudo (those trained too)
