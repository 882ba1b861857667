# pilco-matlab's minimize.m: BFGS with a Wolfe-Powell line search; iterations: the line-search budget
method: minimize
iterations: 75
restarts: 3    # fresh policies tried when a search ends on the reward's plateau (expected return < plateau) or its start cannot be rolled out
plateau: 0.01
# torch.compile the rollout steps (opt-in; README, "Experiments and sweeps")
compile: false
