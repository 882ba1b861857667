"""The saturating reward of PILCO and of the paper, deterministic and in expectation.

.. math::

    R(p) = \\exp\\big(-\\tfrac12 (p - p^*)^\\top W (p - p^*)\\big), \\qquad W = \\tfrac{2}{w^2} I,

so that ``w = 0.5`` gives the paper's ``exp(-||p - p*||^2 / 0.5^2)``. Under ``p ~ N(mu, Sigma)``

.. math::

    \\mathbb E[R] = |I + \\Sigma W|^{-1/2}
        \\exp\\big(-\\tfrac12 (\\mu - p^*)^\\top W (I + \\Sigma W)^{-1} (\\mu - p^*)\\big).

``p`` is the pole-tip position: ``(l sin θ, -l cos θ)`` for the pendulum and
``(x + l sin θ, -l cos θ)`` for the cart-pole (θ = 0 hanging down), with target ``(0, l)``:
upright, above the start position. The literal state-space form (``reward_form="state"``) uses
``p = s`` with target the upright state (:func:`upright_state`). Both environments and the
planner use these functions.

References:
    M. P. Deisenroth. Efficient reinforcement learning using Gaussian processes. KIT, 2010, §3.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "saturating_reward",
    "pole_tip",
    "tip_target",
    "upright_state",
    "expected_saturating_reward",
    "DEFAULT_WIDTH",
    "REWARD_FORMS",
]

DEFAULT_WIDTH = 0.5
REWARD_FORMS = ("tip", "state")


def pole_tip(state, length: float, cart: bool = False):
    """Pole-tip position ``[..., 2]`` of states ``[..., 2]`` (pendulum) or ``[..., 4]`` (cart-pole)."""
    lib = torch if isinstance(state, torch.Tensor) else np
    state = state if lib is torch else np.asarray(state, dtype=np.float64)
    theta = state[..., 2] if cart else state[..., 0]
    x = state[..., 0] if cart else 0.0
    return lib.stack([x + length * lib.sin(theta), -length * lib.cos(theta)], -1)


def tip_target(length: float):
    """Target tip position ``[2]``: the pole upright above the start position."""
    return np.array([0.0, float(length)])


def upright_state(state_dim: int):
    """Target state ``[S]`` of the literal state-space reward: ``[π, 0]`` or ``[0, 0, π, 0]``."""
    if state_dim not in (2, 4):
        raise ValueError(f"state_dim must be 2 (pendulum) or 4 (cart-pole), got {state_dim}")
    return np.array([np.pi, 0.0]) if state_dim == 2 else np.array([0.0, 0.0, np.pi, 0.0])


def saturating_reward(p, target, width: float = DEFAULT_WIDTH):
    """``exp(-||p - p*||^2 / width^2)`` for positions ``[..., P]`` and target ``[P]``."""
    lib = torch if isinstance(p, torch.Tensor) else np
    if lib is torch:
        target = torch.as_tensor(target, dtype=p.dtype, device=p.device)
    else:
        target = np.asarray(target, dtype=np.float64)
    d = p - target
    return lib.exp(-(d * d).sum(-1) / width**2)


def expected_saturating_reward(mean: torch.Tensor, cov: torch.Tensor, target, width: float = DEFAULT_WIDTH):
    """Exact ``E[R(p)]`` for ``p ~ N(mean [*B, P], cov [*B, P, P])``; returns ``[*B]``."""
    target = torch.as_tensor(target, dtype=mean.dtype, device=mean.device)
    p = mean.shape[-1]
    w = 2.0 / width**2
    eye = torch.eye(p, dtype=mean.dtype, device=mean.device)
    a = eye + w * cov  # I + Sigma W
    d = (mean - target).unsqueeze(-1)
    sol = torch.linalg.solve(a, d)  # (I + Sigma W)^{-1} (mu - p*)
    quad = w * (d * sol).sum((-1, -2))
    return torch.exp(-0.5 * quad) / torch.sqrt(torch.linalg.det(a))
