# @package _global_
# each member uses the dependent GP over every member only where it predicts the member's held-out
# newest episode better than the member's own GP does (held-out log predictive density); else alone
fleet:
  strategy: guarded
experiment:
  data: guarded
model:
  coupling: dependent
