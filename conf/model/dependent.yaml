# DependentGP with C learned by marginal likelihood (every other setting: fleet_rl.experiments.config.ModelConfig)
coupling: dependent
