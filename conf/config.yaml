# fleet_rl experiments: python scripts/run.py +experiment=NAME [key=value ...]   (or: fleet-rl ...)
# NAME: upper_bound, naive, dependent_gp, correlation_sweep (pendulum); target_only, all_agents,
# most_similar (cart-pole); fleet (fleet.size members learning at once; strategy=independent, pooled,
# dependent, top_k, guarded or guarded_returns). Schema: fleet_rl/experiments/config.py (a misspelt key or
# wrong type fails).
defaults:
  - fleet_rl_schema
  - env: pendulum
  - model: dependent
  - policy: rbf
  - optim: lbfgs
  - scenario: ${env}   # the environment's settings where the paper is silent (cart-pole: pilco-matlab's)
  - _self_

# Top-level keys (seed, trials, episodes, horizon, cache_dir, stop_after_episode, progress, threads,
# device, mass_grid) and the fleet agents' pre-training budget (pretrain.*: by default the run's own
# episodes, horizon and optim.iterations) take their defaults from the schema;
# `python scripts/run.py +experiment=NAME --cfg job` prints the whole configuration.

hydra:
  # the command line writes .hydra/ itself, once a run has passed its checks
  output_subdir: null
  job:
    name: fleet_rl
    config:
      override_dirname:
        exclude_keys: [experiment, stop_after_episode, progress, cache_dir, hydra.launcher.n_jobs]
  # deterministic directories, so that rerunning the same command continues (or skips) the run
  run:
    dir: outputs/runs/${experiment.name}/${hydra.job.override_dirname}
  sweep:
    dir: outputs/multirun
    subdir: ${experiment.name}/${hydra.job.override_dirname}
