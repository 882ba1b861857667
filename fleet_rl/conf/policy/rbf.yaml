# RBF-network policy (fleet_rl.fleet.config.PolicyConfig): the paper's 10 basis functions, sine squashing;
# form: weights, or congp (pilco-matlab's pseudo-targets, sigma_f and sigma_n fixed), or pseudo (those trained too)
