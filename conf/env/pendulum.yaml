# Pendulum swing-up fleet (docs/design.md, "Settings"): agent 0 (target) and agent 1, pole masses 1.0 and 1.5 kg
_target_: fleet_rl.fleet.agents.make_fleet_env
name: pendulum
agents:
  - mass: 1.0
  - mass: 1.5
common:
  length: 1.0
  friction: 0.01
  max_torque: 2.5
