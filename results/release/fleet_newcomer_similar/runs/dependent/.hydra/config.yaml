env:
  _target_: fleet_rl.fleet.agents.make_fleet_env
  name: cartpole
  agents:
  - pole_length: 0.5
    pole_mass: 0.5
    cart_mass: 0.5
  - pole_length: 0.55
    pole_mass: 0.5
    cart_mass: 0.5
  - pole_length: 0.7
    pole_mass: 0.5
    cart_mass: 0.3
  - pole_length: 0.3
    pole_mass: 0.3
    cart_mass: 0.3
  - pole_length: 0.5
    pole_mass: 0.5
    cart_mass: 0.8
  common:
    friction: 0.1
    max_force: 10.0
    reward_width: 0.35355339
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
  num_inducing: 150
  inducing_seed: 0
  inducing_jitter: 1.0e-08
  fit_subset: 1000
policy:
  _target_: fleet_rl.pilco.make_policy
  num_basis: 10
  squash: gsat
  form: congp
  trig_lengthscale: 0.7
  noisy_input: true
optim:
  method: minimize
  iterations: 150
  lr: 0.01
  restarts: 3
  plateau: 0.01
  unit_steps: false
  compile: false
experiment:
  name: fleet
  learners: null
  policies: per_agent
  data: all
  sweep_agent: null
  sweep_param: mass
pretrain:
  episodes: ${episodes}
  horizon: ${horizon}
  iterations: ${optim.iterations}
fleet:
  size: 5
  spread_param: pole_length
  spread:
  - 0.5
  - 0.7
  base: {}
  dissimilar:
    actuation: -1.0
  strategy: dependent
  top_k: 2
  select_episodes: 1
  arrival: newcomers
  newcomers: 1
  experience: 5
  stagger: 2
seed: 0
trials: 10
episodes: 7
horizon: 40
mass_grid: null
cache_dir: /work/release_out/fleet_newcomer_similar/cache
stop_after_episode: null
progress: false
threads: 1
device: cpu
