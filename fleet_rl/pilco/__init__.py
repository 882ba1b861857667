"""PILCO: transforms, RBF policy, reward, moment-matched rollout, policy search and real episodes.

Nothing here knows about fleets beyond an agent index. The loop that puts these together is
:class:`fleet_rl.fleet.loop.Trial` (single-agent form: :func:`fleet_rl.fleet.loop.pilco`).

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
"""

from fleet_rl.pilco.episodes import Episode, make_policy, run_episode, transitions
from fleet_rl.pilco.lockstep import lockstep_map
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
    "rollout",
    "run_episode",
    "transitions",
]
