# DependentGP with C = all-ones: one process for all samples
coupling: pooled
