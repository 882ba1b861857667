"""Fleets of swing-up environments: the paper's agent parameters and a builder.

``PENDULUM_FLEET`` and ``CARTPOLE_FLEET`` are lists of per-agent keyword arguments (agent 0 is
the target), and ``PAPER_COMMON`` holds the settings every agent of a task shares; all are read
from the experiments' env configs (``conf/env/``). ``make_fleet`` turns such a list into
gymnasium environments; ``make_fleet("cartpole")`` builds the paper's fleet as the experiments do.

References:
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here),
    §5.1 (pendulum: pole masses 1.0 and 1.5 kg) and Table 1 (cart-pole).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import Enum

import gymnasium as gym
from omegaconf import OmegaConf

from fleet_rl import conf
from fleet_rl._checks import brief, integer

__all__ = [
    "EnvName",
    "PENDULUM_ID",
    "CARTPOLE_ID",
    "ENV_IDS",
    "PENDULUM_FLEET",
    "CARTPOLE_FLEET",
    "PAPER_FLEETS",
    "PAPER_COMMON",
    "make_fleet",
]


class EnvName(str, Enum):
    """The swing-up tasks by short name."""

    pendulum = "pendulum"
    cartpole = "cartpole"


PENDULUM_ID = "fleet_rl/PendulumSwingUp-v0"
CARTPOLE_ID = "fleet_rl/CartPoleSwingUp-v0"
ENV_IDS = {EnvName.pendulum.value: PENDULUM_ID, EnvName.cartpole.value: CARTPOLE_ID}


def _paper_config(name: str) -> dict:
    """``conf/env/<name>.yaml``: the one place the paper's fleets are written down."""
    return OmegaConf.to_container(OmegaConf.create(conf.path("env", f"{name}.yaml").read_text()))


_PAPER = {name.value: _paper_config(name.value) for name in EnvName}
PENDULUM_FLEET: list[dict] = [dict(a) for a in _PAPER["pendulum"]["agents"]]  # §5.1: 1.0 and 1.5 kg
CARTPOLE_FLEET: list[dict] = [dict(a) for a in _PAPER["cartpole"]["agents"]]  # Table 1: 0 target, 1 most similar

# by task
PAPER_FLEETS: dict[str, list[dict]] = {EnvName.pendulum.value: PENDULUM_FLEET, EnvName.cartpole.value: CARTPOLE_FLEET}
# the keyword arguments every agent of the paper's fleet shares (e.g. the cart-pole's reward width)
PAPER_COMMON: dict[str, dict] = {name: dict(_PAPER[name].get("common") or {}) for name in PAPER_FLEETS}


def make_fleet(env_id_or_short_name: str, agents: list[dict] | None = None, **common) -> list[gym.Env]:
    """One ``gymnasium.make`` environment per agent.

    Args:
        env_id_or_short_name: a registered id, or ``"pendulum"`` / ``"cartpole"``.
        agents: ``A`` dicts of per-agent keyword arguments (e.g. :data:`CARTPOLE_FLEET`). ``None``
            (with a short name): the paper's fleet with its shared settings (:data:`PAPER_COMMON`),
            as the experiments build it; ``common`` then overrides those settings.
        **common: keyword arguments for every agent; an agent's own entries override them.

    Returns:
        ``A`` environments, in the order of ``agents``.

    Raises:
        ValueError: ``agents`` is empty or not a list of dicts, or ``None`` with a registered id
            (and the environments' own errors for bad parameters).
    """
    if agents is None:
        if env_id_or_short_name not in PAPER_FLEETS:
            raise ValueError(
                f"agents=None builds the paper's fleet of {sorted(PAPER_FLEETS)}, got {env_id_or_short_name!r}: "
                "pass the agents' parameters"
            )
        agents, common = PAPER_FLEETS[env_id_or_short_name], {**PAPER_COMMON[env_id_or_short_name], **common}
    if isinstance(agents, Mapping | str) or not isinstance(agents, Sequence) or not agents:
        raise ValueError(f"agents must be a non-empty list of dicts (one per agent), got {brief(agents)}")
    if not all(isinstance(a, Mapping) for a in agents):
        raise ValueError(f"agents must be a non-empty list of dicts (one per agent), got {brief(agents)}")
    steps = common.get("max_episode_steps")
    if steps is not None:
        common["max_episode_steps"] = integer(steps, "max_episode_steps", minimum=1)
    env_id = ENV_IDS.get(env_id_or_short_name, env_id_or_short_name)
    return [gym.make(env_id, **{**common, **agent}) for agent in agents]
