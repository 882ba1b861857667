env:
  _target_: fleet_rl.fleet.agents.make_fleet_env
  name: pendulum
  agents:
  - mass: 1.0
  - mass: 1.5
  common:
    length: 1.0
    friction: 0.01
    max_torque: 2.5
model:
  _target_: fleet_rl.models.DependentGP
  coupling: dependent
  shared_correlation: true
  noise_floor: 1.0e-06
  max_jitter_tries: 6
  fit_iterations: 100
  refit_iterations: 25
  refit_tolerance: 1.0e-06
  snr_max: 500.0
  lengthscale_max: 100.0
  sparse_threshold: 300
  num_inducing: 300
  inducing_seed: 0
  inducing_jitter: 1.0e-08
  fit_subset: null
policy:
  _target_: fleet_rl.pilco.make_policy
  num_basis: 10
  squash: sin
  form: pseudo
  trig_lengthscale: 1.0
  noisy_input: false
optim:
  method: lbfgs
  iterations: 75
  lr: 0.01
  restarts: 3
  plateau: 0.01
  unit_steps: false
  compile: false
experiment:
  name: correlation_sweep
  learners:
  - 0
  - 1
  policies: per_agent
  data: all
  sweep_agent: 1
  sweep_param: mass
pretrain:
  episodes: ${episodes}
  horizon: ${horizon}
  iterations: ${optim.iterations}
fleet:
  size: null
  spread_param: mass
  spread:
  - 0.5
  - 2.5
  base: {}
  dissimilar: null
  strategy: none
  top_k: 2
  select_episodes: 1
  arrival: together
  newcomers: 1
  experience: 5
  stagger: 2
seed: 5
trials: 5
episodes: 7
horizon: 40
mass_grid:
- 0.5
- 0.75
- 1.0
- 1.25
- 1.5
- 1.75
- 2.0
- 2.5
cache_dir: /work/release_out/reproduction/cache
stop_after_episode: null
progress: false
threads: 1
device: cpu
