"""PILCO: transforms, RBF policy, reward, moment-matched rollout and policy search."""
