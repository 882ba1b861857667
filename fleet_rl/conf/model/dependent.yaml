# DependentGP with C learned by marginal likelihood (every other setting: fleet_rl.fleet.config.ModelConfig)
coupling: dependent
