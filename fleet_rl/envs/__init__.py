"""Parametrised pendulum and cart-pole swing-up environments (gymnasium), registered on import.

* ``gymnasium.make("fleet_rl/PendulumSwingUp-v0", mass=1.0, length=1.0, friction=0.01, max_torque=2.5)``
* ``gymnasium.make("fleet_rl/CartPoleSwingUp-v0", pole_length=0.5, pole_mass=0.5, cart_mass=0.5,
  friction=0.1, max_force=10.0)``

Both take ``dt=0.1``, ``gravity=9.82``, ``noise_std=0.01``, ``reward_width=0.5``, ``substeps=50`` and
``render_mode`` (``None`` or ``"rgb_array"``), and stop after 40 steps.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here), §5.
"""

from __future__ import annotations

import gymnasium as gym

from fleet_rl.envs.base import SwingUpEnv
from fleet_rl.envs.cartpole import CartPoleSwingUpEnv
from fleet_rl.envs.fleet import (
    CARTPOLE_FLEET,
    CARTPOLE_ID,
    ENV_IDS,
    PAPER_COMMON,
    PENDULUM_FLEET,
    PENDULUM_ID,
    make_fleet,
)
from fleet_rl.envs.pendulum import PendulumSwingUpEnv

__all__ = [
    "SwingUpEnv",
    "PendulumSwingUpEnv",
    "CartPoleSwingUpEnv",
    "PENDULUM_ID",
    "CARTPOLE_ID",
    "ENV_IDS",
    "PENDULUM_FLEET",
    "CARTPOLE_FLEET",
    "PAPER_COMMON",
    "make_fleet",
]

MAX_EPISODE_STEPS = 40

for _id, _entry in (
    (PENDULUM_ID, "fleet_rl.envs.pendulum:PendulumSwingUpEnv"),
    (CARTPOLE_ID, "fleet_rl.envs.cartpole:CartPoleSwingUpEnv"),
):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=MAX_EPISODE_STEPS)
