"""Fleets of swing-up environments: the paper's agent parameters and a builder.

``PENDULUM_FLEET`` and ``CARTPOLE_FLEET`` are lists of per-agent keyword arguments (agent 0 is
the target), ``make_fleet`` turns such a list into gymnasium environments.

References:
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here),
    §5.1 (pendulum: pole masses 1.0 and 1.5 kg) and Table 1 (cart-pole).
"""

from __future__ import annotations

from enum import Enum

import gymnasium as gym

__all__ = [
    "EnvName",
    "PENDULUM_ID",
    "CARTPOLE_ID",
    "ENV_IDS",
    "PENDULUM_FLEET",
    "CARTPOLE_FLEET",
    "PAPER_FLEETS",
    "make_fleet",
]


class EnvName(str, Enum):
    """The swing-up tasks by short name."""

    pendulum = "pendulum"
    cartpole = "cartpole"


PENDULUM_ID = "fleet_rl/PendulumSwingUp-v0"
CARTPOLE_ID = "fleet_rl/CartPoleSwingUp-v0"
ENV_IDS = {EnvName.pendulum.value: PENDULUM_ID, EnvName.cartpole.value: CARTPOLE_ID}

PENDULUM_FLEET: list[dict] = [{"mass": 1.0}, {"mass": 1.5}]

CARTPOLE_FLEET: list[dict] = [
    {"pole_length": 0.50, "pole_mass": 0.50, "cart_mass": 0.50},  # 0: target
    {"pole_length": 0.55, "pole_mass": 0.50, "cart_mass": 0.50},
    {"pole_length": 0.70, "pole_mass": 0.50, "cart_mass": 0.30},
    {"pole_length": 0.30, "pole_mass": 0.30, "cart_mass": 0.30},
    {"pole_length": 0.50, "pole_mass": 0.50, "cart_mass": 0.80},
]

# by task: the configs' env groups read these (``agents: ${paper_fleet:cartpole}``)
PAPER_FLEETS: dict[str, list[dict]] = {EnvName.pendulum.value: PENDULUM_FLEET, EnvName.cartpole.value: CARTPOLE_FLEET}


def make_fleet(env_id_or_short_name: str, agents: list[dict], **common) -> list[gym.Env]:
    """One ``gymnasium.make`` environment per agent.

    Args:
        env_id_or_short_name: a registered id, or ``"pendulum"`` / ``"cartpole"``.
        agents: ``A`` dicts of per-agent keyword arguments (e.g. :data:`CARTPOLE_FLEET`).
        **common: keyword arguments for every agent; an agent's own entries override them.

    Returns:
        ``A`` environments, in the order of ``agents``.
    """
    env_id = ENV_IDS.get(env_id_or_short_name, env_id_or_short_name)
    return [gym.make(env_id, **{**common, **agent}) for agent in agents]
