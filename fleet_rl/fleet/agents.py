"""A fleet's environments and task specs, built from the ``env`` config group (its ``_target_``)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym

from fleet_rl._checks import integer
from fleet_rl.envs.fleet import ENV_IDS, make_fleet
from fleet_rl.errors import ConfigError
from fleet_rl.pilco.rollout import TaskSpec

__all__ = ["FleetEnv", "make_fleet_env", "task_spec"]


@dataclass
class FleetEnv:
    """``A`` agents of one task: ``envs[i]`` with parameters ``params[i]`` and task spec ``specs[i]``."""

    name: str
    params: list[dict]
    envs: list[gym.Env]
    specs: list[TaskSpec]

    @property
    def num_agents(self) -> int:
        return len(self.envs)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def task_spec(name: str, env: gym.Env) -> TaskSpec:
    """The :class:`TaskSpec` of an environment (pole length, action bound and reward width from the env)."""
    u = env.unwrapped
    if name == "pendulum":
        return TaskSpec.pendulum(u.length, u.max_action, u.reward_width)
    if name == "cartpole":
        return TaskSpec.cartpole(u.length, u.max_action, u.reward_width)
    raise ConfigError(f"env.name must be one of {sorted(ENV_IDS)}, got {name!r}")


def make_fleet_env(name, agents, common=None, max_episode_steps: int | None = None) -> FleetEnv:
    """Build (and so validate) every agent's environment.

    Args:
        name: ``"pendulum"`` or ``"cartpole"``.
        agents: per-agent keyword arguments of the environment (agent 0 first).
        common: keyword arguments for every agent (an agent's own entries win).
        max_episode_steps: time limit of the environments (default: the registered one).

    Raises:
        ConfigError: one line naming the agent and the problem (a bad value or an unknown parameter).
    """
    name = str(getattr(name, "value", name))
    if name not in ENV_IDS:
        raise ConfigError(f"env.name must be one of {sorted(ENV_IDS)}, got {name!r}")
    common = dict(common or {})
    if max_episode_steps is not None:
        try:
            common["max_episode_steps"] = integer(max_episode_steps, "max_episode_steps", minimum=1)
        except ValueError as err:
            raise ConfigError(str(err)) from None
    params = [{**{k: v for k, v in common.items() if k != "max_episode_steps"}, **dict(a)} for a in agents]
    if not params:
        raise ConfigError("env.agents must list at least one agent")
    envs = []
    for i, agent in enumerate(agents):
        try:
            envs += make_fleet(name, [dict(agent)], **common)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"env agent {i} ({name}, {dict(agent)}): {err}") from None
    return FleetEnv(name, params, envs, [task_spec(name, e) for e in envs])
