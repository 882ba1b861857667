# @package _global_
# each member searches two policies, through the dependent GP over every member and through its own
# GP, and keeps the shared one only where its own GP expects a higher return of it; else alone
fleet:
  strategy: guarded_returns
experiment:
  data: guarded_returns
model:
  coupling: dependent
