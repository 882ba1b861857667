# L-BFGS with strong-Wolfe line search (PILCO); iterations: the iteration cap (default 75). Restarts on a plateau,
# compile and unit_steps: fleet_rl.experiments.config.OptimConfig
method: lbfgs
