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

The names below are imported on first use (PEP 562), so that the command line, which needs only the
runner, does not load scipy and matplotlib, which only the reports and figures use.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "EXPERIMENTS": "config",
    "Config": "config",
    "DataSharing": "sharing",
    "FleetEnv": "agents",
    "Policies": "sharing",
    "Seeding": "trial",
    "Trial": "trial",
    "TrialSetup": "trial",
    "build_plan": "runner",
    "claims_report": "claims",
    "collect": "collect",
    "fleet_report": "fleet_report",
    "guard_shares": "guard",
    "heldout_log_likelihood": "guard",
    "make_figures": "plots",
    "make_fleet_env": "agents",
    "read_episodes": "results",
    "reproduce": "reproduce",
    "run_experiment": "runner",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Import an exported name's module on first access."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
