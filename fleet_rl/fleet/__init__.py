"""Fleet learning: the PILCO loop over several agents, which samples each model sees, the guards,
and the fleet agents' pre-training.

* :mod:`~fleet_rl.fleet.loop`: the PILCO loop (:class:`Trial`, one fleet learning run, and
  :func:`pilco`, its single-agent form) and its seeding;
* :mod:`~fleet_rl.fleet.agents`: a fleet's environments and task specs;
* :mod:`~fleet_rl.fleet.sharing`: which agents' samples a learner's model sees;
* :mod:`~fleet_rl.fleet.guard`: the held-out guard on what a member takes from the others;
* :mod:`~fleet_rl.fleet.pretrain`: the cart-pole fleet agents' cached pre-training;
* :mod:`~fleet_rl.fleet.state`: the state of learning as files (checkpoints and cache entries).

What each experiment is: ``docs/design.md``, "Experiments"; running them: :mod:`fleet_rl.experiments`.
"""

from fleet_rl.fleet.agents import FleetEnv, make_fleet_env
from fleet_rl.fleet.guard import guard_shares, heldout_log_likelihood
from fleet_rl.fleet.loop import EpisodeResult, Seeding, Trial, TrialSetup, pilco
from fleet_rl.fleet.sharing import DataSharing, Policies

__all__ = [
    "DataSharing",
    "EpisodeResult",
    "FleetEnv",
    "Policies",
    "Seeding",
    "Trial",
    "TrialSetup",
    "guard_shares",
    "heldout_log_likelihood",
    "make_fleet_env",
    "pilco",
]
