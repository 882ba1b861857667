# fleet_rl experiments: python scripts/run.py +experiment=NAME [key=value ...]   (or: fleet-rl ...)
# NAME: upper_bound, naive, dependent_gp, correlation_sweep (pendulum); target_only, all_agents,
# most_similar (cart-pole); fleet (fleet.size members learning at once; strategy=independent, pooled,
# dependent, top_k or guarded). Schema: fleet_rl/fleet/config.py (a misspelt key or wrong type fails).
defaults:
  - fleet_rl_schema
  - env: pendulum
  - model: dependent
  - policy: rbf
  - optim: lbfgs
  - scenario: ${env}   # the environment's settings where the paper is silent (cart-pole: pilco-matlab's)
  - _self_

seed: 0
trials: 1          # seeds seed, seed+1, ..., seed+trials-1 in lockstep, in one process and one run directory
episodes: 7        # learned episodes after the random one (episode 0)
horizon: 40        # steps per episode and planning horizon
cache_dir: ${hydra:runtime.cwd}/outputs/cache   # fleet agents' pre-training (cart-pole)
stop_after_episode: null   # stop (as if killed) after this episode; rerunning continues the run
progress: null     # progress bars; null: only when stderr is a terminal
threads: 0         # torch threads per run (0: torch's default); e.g. 1 with hydra/launcher=joblib

# fleet agents' own target-only PILCO (cart-pole), cached per seed
pretrain:
  episodes: ${episodes}
  horizon: ${horizon}
  iterations: ${optim.iterations}

hydra:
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
