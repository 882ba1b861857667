"""Fleet experiments: configs, the runner, checkpoints, pre-training cache, results, figures.

What each experiment is: ``docs/design.md``, "Experiments".

* :mod:`~fleet_rl.fleet.config`: structured-config schemas (Hydra ConfigStore);
* :mod:`~fleet_rl.fleet.agents`: a fleet's environments and task specs;
* :mod:`~fleet_rl.fleet.sharing`: which agents' samples a learner's model sees;
* :mod:`~fleet_rl.fleet.trial`: one fleet learning run (PILCO over several agents) and its seeding;
* :mod:`~fleet_rl.fleet.runner`: validation, trials, per-episode checkpoints;
* :mod:`~fleet_rl.fleet.pretrain`: the cart-pole fleet agents' cached pre-training;
* :mod:`~fleet_rl.fleet.checkpoint`, :mod:`~fleet_rl.fleet.results`: atomic files;
* :mod:`~fleet_rl.fleet.collect`, :mod:`~fleet_rl.fleet.plots`: merge a sweep's runs, draw the figures;
* :mod:`~fleet_rl.fleet.guard`, :mod:`~fleet_rl.fleet.fleet_report`, :mod:`~fleet_rl.fleet.fleet_results`: the
  fleet experiment's guard, report and driver;
* :mod:`~fleet_rl.fleet.reproduce`, :mod:`~fleet_rl.fleet.claims`, :mod:`~fleet_rl.fleet.provenance`: the whole
  paper in one command and its generated claims report;
* :mod:`~fleet_rl.fleet.cli`: the ``fleet-rl`` command line.
"""

from fleet_rl.fleet.agents import FleetEnv, make_fleet_env  # noqa: E402
from fleet_rl.fleet.claims import claims_report  # noqa: E402
from fleet_rl.fleet.collect import collect  # noqa: E402
from fleet_rl.fleet.config import EXPERIMENTS, Config, DataSharing, Policies  # noqa: E402
from fleet_rl.fleet.fleet_report import fleet_report  # noqa: E402
from fleet_rl.fleet.guard import guard_shares, heldout_log_likelihood  # noqa: E402
from fleet_rl.fleet.plots import make_figures  # noqa: E402
from fleet_rl.fleet.reproduce import reproduce  # noqa: E402
from fleet_rl.fleet.results import read_episodes  # noqa: E402
from fleet_rl.fleet.runner import build_plan, run_experiment  # noqa: E402
from fleet_rl.fleet.trial import Seeding, Trial, TrialSetup  # noqa: E402

__all__ = [
    "EXPERIMENTS",
    "Config",
    "DataSharing",
    "FleetEnv",
    "Policies",
    "Seeding",
    "Trial",
    "TrialSetup",
    "build_plan",
    "claims_report",
    "collect",
    "fleet_report",
    "guard_shares",
    "heldout_log_likelihood",
    "make_figures",
    "make_fleet_env",
    "read_episodes",
    "reproduce",
    "run_experiment",
]
