method: adam
iterations: 300
lr: 0.01
restarts: 3    # fresh policies tried when a search ends on the reward's plateau (expected return < plateau) or its start cannot be rolled out
plateau: 0.01
# torch.compile the rollout steps (opt-in; README, "Experiments and sweeps")
compile: false
