"""Experiments: the Hydra configuration, the run plan, the runner, checkpoints and result files.

* :mod:`~fleet_rl.experiments.config`: structured-config schemas (Hydra ConfigStore) and the
  experiment names;
* :mod:`~fleet_rl.experiments.compose`: a command's configuration composed and checked without
  running it, and errors on one line;
* :mod:`~fleet_rl.experiments.runner`: the plan (every check, before any compute), trials and
  per-episode checkpoints;
* :mod:`~fleet_rl.experiments.checkpoint`: a run directory's checkpoint;
* :mod:`~fleet_rl.experiments.results`: a run's result files (``episodes.csv``, ...);
* :mod:`~fleet_rl.experiments.provenance`: the code version and machine a run records.
"""

from fleet_rl.experiments.config import EXPERIMENTS, Config
from fleet_rl.experiments.results import read_episodes
from fleet_rl.experiments.runner import build_plan, run_experiment

__all__ = ["EXPERIMENTS", "Config", "build_plan", "read_episodes", "run_experiment"]
