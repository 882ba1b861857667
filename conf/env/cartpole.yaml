# Cart-pole swing-up fleet of the paper's Table 1: agent 0 is the target, 1 is the most similar
_target_: fleet_rl.fleet.agents.make_fleet_env
name: cartpole
agents:
  - {pole_length: 0.50, pole_mass: 0.50, cart_mass: 0.50}
  - {pole_length: 0.55, pole_mass: 0.50, cart_mass: 0.50}
  - {pole_length: 0.70, pole_mass: 0.50, cart_mass: 0.30}
  - {pole_length: 0.30, pole_mass: 0.30, cart_mass: 0.30}
  - {pole_length: 0.50, pole_mass: 0.50, cart_mass: 0.80}
common:
  friction: 0.1
  max_force: 10.0
  # pilco-matlab's cart-pole cost width 0.25 (its exp(-d²/(2·0.25²)) is exp(-d²/w²) with this w);
  # with the paper's w = 0.5 the policy search settles on spinning the pole (docs/settings.md, "Cart-pole")
  reward_width: 0.35355339
