"""Fleet experiments (design.md §6): configs, the runner, checkpoints, pre-training cache, results, figures.

* :mod:`~fleet_rl.fleet.config`: structured-config schemas (Hydra ConfigStore);
* :mod:`~fleet_rl.fleet.agents`: a fleet's environments and task specs;
* :mod:`~fleet_rl.fleet.sharing`: which agents' samples a learner's model sees;
* :mod:`~fleet_rl.fleet.trial`: one fleet learning run (PILCO over several agents) and its seeding;
* :mod:`~fleet_rl.fleet.runner`: validation, trials, per-episode checkpoints;
* :mod:`~fleet_rl.fleet.pretrain`: the cart-pole fleet agents' cached pre-training;
* :mod:`~fleet_rl.fleet.checkpoint`, :mod:`~fleet_rl.fleet.results`: atomic files;
* :mod:`~fleet_rl.fleet.collect`, :mod:`~fleet_rl.fleet.plots`: merge a sweep's runs, draw the figures;
* :mod:`~fleet_rl.fleet.cli`: the ``fleet-rl`` command line.
"""
