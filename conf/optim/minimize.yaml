# pilco-matlab's minimize.m: BFGS with a Wolfe-Powell line search; iterations: the line-search budget
method: minimize
