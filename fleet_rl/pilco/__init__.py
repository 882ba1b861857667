"""PILCO: transforms, RBF policy, reward, moment-matched rollout and policy search.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
"""

from fleet_rl.pilco.loop import pilco
from fleet_rl.pilco.policy import RBFPolicy
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout
from fleet_rl.pilco.search import expected_return, optimise_policy, optimise_with_restarts

__all__ = [
    "RBFPolicy",
    "RolloutError",
    "TaskSpec",
    "expected_return",
    "optimise_policy",
    "optimise_with_restarts",
    "pilco",
    "rollout",
]
