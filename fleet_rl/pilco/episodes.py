"""Real episodes and what PILCO builds from them: running a policy in an environment
(:func:`run_episode`), the GP's training data (:func:`transitions`) and a policy's initialisation
from the start distribution (:func:`make_policy`).

The loop that uses them (fit → optimise → run → add samples) is :class:`fleet_rl.fleet.loop.Trial`;
:func:`fleet_rl.fleet.loop.pilco` is its single-agent form.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO. ICML 2011, Algorithm 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fleet_rl.pilco.policy import RBFPolicy
from fleet_rl.pilco.rollout import TaskSpec, augment_state

__all__ = ["Episode", "run_episode", "transitions", "make_policy"]


@dataclass
class Episode:
    """One real episode: ``states [H + 1, S]`` (observed), ``actions [H, U]``, ``rewards [H]``."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())

    def held(self, steps: int = 10, threshold: float = 0.5) -> bool:
        """Swung up and held: the reward is >= ``threshold`` at each of the last ``steps`` steps.

        With the width-0.5 saturating reward, 0.5 means the tip is within 0.42 m of the target.
        """
        return bool(len(self.rewards) >= steps and (self.rewards[-steps:] >= threshold).all())


def run_episode(env, spec: TaskSpec, horizon: int, policy: RBFPolicy | None, rng: np.random.Generator, seed: int):
    """Run ``horizon`` steps with ``policy`` (uniform random actions in ±u_max when ``None``)."""
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    for _ in range(horizon):
        if policy is None:
            a = rng.uniform(-spec.u_max, spec.u_max, size=1)
        else:
            with torch.no_grad():
                z = augment_state(torch.as_tensor(obs, dtype=torch.float64), spec.angles)
                a = policy(z[list(spec.policy_inputs)].unsqueeze(0))[0].numpy()
        obs, r, _, _, _ = env.step(a)
        states.append(obs)
        actions.append(np.asarray(a, dtype=np.float64).reshape(-1))
        rewards.append(r)
    return Episode(np.array(states), np.array(actions), np.array(rewards))


def transitions(episodes: list[Episode], spec: TaskSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """GP training data of episodes: ``inputs [n, D]`` (selected augmented state + action), ``targets [n, S]``."""
    xs, ys = [], []
    for ep in episodes:
        s = torch.as_tensor(ep.states, dtype=torch.float64)
        z = augment_state(s[:-1], spec.angles)[:, list(spec.gp_inputs)]
        xs.append(torch.cat([z, torch.as_tensor(ep.actions, dtype=torch.float64)], -1))
        ys.append(s[1:] - s[:-1])
    return torch.cat(xs), torch.cat(ys)


def make_policy(
    spec: TaskSpec,
    num_basis: int,
    generator: torch.Generator,
    squash: str = "sin",
    form: str = "weights",
    trig_lengthscale: float = 1.0,
    noisy_input: bool = False,
) -> RBFPolicy:
    """An RBF policy with centres drawn from the start distribution's augmented state (as PILCO).

    ``squash``, ``form`` and ``noisy_input`` are :class:`~fleet_rl.pilco.policy.RBFPolicy`'s.
    ``trig_lengthscale`` is the initial length-scale of the policy's sin/cos inputs (the others
    start at 1; pilco-matlab starts sin/cos at 0.7).
    """
    chol = torch.linalg.cholesky(spec.start_cov)
    s = spec.start_mean + torch.randn(num_basis, spec.state_dim, generator=generator, dtype=torch.float64) @ chol.T
    centres = augment_state(s, spec.angles)[:, list(spec.policy_inputs)]
    trig = set(range(spec.state_dim, spec.aug_dim))
    lengthscales = torch.tensor(
        [trig_lengthscale if i in trig else 1.0 for i in spec.policy_inputs], dtype=torch.float64
    )
    return RBFPolicy(
        len(spec.policy_inputs),
        1,
        spec.u_max,
        num_basis,
        str(getattr(squash, "value", squash)),
        centres,
        generator,
        str(getattr(form, "value", form)),
        lengthscales,
        noisy_input,
    )
