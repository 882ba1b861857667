# L-BFGS with strong-Wolfe line search (PILCO); iterations: the iteration cap
method: lbfgs
iterations: 75
