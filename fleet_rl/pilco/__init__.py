"""PILCO: transforms, RBF policy, reward, moment-matched rollout and policy search.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
"""

from fleet_rl.pilco.lockstep import lockstep_map
from fleet_rl.pilco.loop import Episode, make_policy, pilco, run_episode, transitions
from fleet_rl.pilco.policy import PolicyForm, RBFPolicy, Squash
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout
from fleet_rl.pilco.search import Method, SearchReport, expected_return, optimise_policy, optimise_with_restarts

__all__ = [
    "Episode",
    "Method",
    "PolicyForm",
    "RBFPolicy",
    "RolloutError",
    "Squash",
    "TaskSpec",
    "expected_return",
    "lockstep_map",
    "make_policy",
    "optimise_policy",
    "optimise_with_restarts",
    "SearchReport",
    "pilco",
    "rollout",
    "run_episode",
    "transitions",
]
