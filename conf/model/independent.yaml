# DependentGP with C = I: the agents share hyperparameters, not samples
coupling: independent
