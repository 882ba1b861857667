"""Sharing strategies: which agents' samples a learner's model sees (``docs/design.md``, "Experiments").

* ``own``: the learner's samples only (target-only PILCO);
* ``all``: every agent's samples (one pooled process, or a dependent GP over all agents);
* ``most_similar``: fit a dependent GP over all agents, take the agent with the highest learned
  correlation with the learner, and learn from the learner's samples plus that agent's;
* ``top_k``: the same with the ``k`` most correlated agents, the selection fit seeing only every
  agent's newest episodes: each learner's model is over ``k + 1`` agents, so a fleet's models cost
  linearly in its size (a dependent GP over all ``N`` agents costs ``O((N m)^3)`` for ``m`` samples each);
* ``guarded``: every agent's samples where they predict the learner's held-out samples better
  than its own do, else its own (:mod:`fleet_rl.fleet.guard`);
* ``guarded_returns``: two policies, one searched through every agent's samples and one through
  the learner's own; the first is kept only where the learner's own GP expects it to return more
  (:mod:`fleet_rl.fleet.guard`).
"""

from __future__ import annotations

from enum import Enum

import numpy as np
import torch

__all__ = [
    "Arrival",
    "Policies",
    "DataSharing",
    "candidate_agents",
    "correlation_matrix",
    "most_similar",
    "top_partners",
]


class Policies(str, Enum):
    """Who owns a policy: one ``shared`` by every learner, or one ``per_agent``."""

    shared = "shared"
    per_agent = "per_agent"


class DataSharing(str, Enum):
    """Which agents' samples a learner's model is fitted on (the module docstring)."""

    all = "all"
    own = "own"
    most_similar = "most_similar"
    top_k = "top_k"
    guarded = "guarded"
    guarded_returns = "guarded_returns"


class Arrival(str, Enum):
    """When a fleet's members join it.

    * ``together``: every member from episode 0, from scratch;
    * ``newcomers``: the newcomers join members that have already learned on their own for some
      episodes (their own PILCO runs), and the whole fleet goes on learning;
    * ``staggered``: one member joins every few episodes, from scratch.
    """

    together = "together"
    newcomers = "newcomers"
    staggered = "staggered"


def candidate_agents(mode: DataSharing, owner: int, available: list[int]) -> tuple[int, ...]:
    """The agents whose samples the model of ``owner`` is fitted on (``most_similar``: all, to choose from)."""
    if mode == DataSharing.own:
        return (owner,)
    return tuple(sorted(available))


def correlation_matrix(model) -> np.ndarray:
    """The model's ``[A, A]`` correlation (the mean over outputs when it has one per output)."""
    c = model.correlation.detach()
    if c.dim() == 3:
        c = c.mean(0)
    return c.to(torch.float64).numpy().copy()


def most_similar(corr: np.ndarray, agents: tuple[int, ...], owner: int) -> tuple[int, float]:
    """The agent of ``agents`` (model order) other than ``owner`` with the highest ``C[owner, j]`` (ties: lowest id)."""
    i = agents.index(owner)
    best = max((a for a in agents if a != owner), key=lambda a: (corr[i, agents.index(a)], -a))
    return best, float(corr[i, agents.index(best)])


def top_partners(corr: np.ndarray, agents: tuple[int, ...], owner: int, k: int) -> tuple[int, ...]:
    """The ``min(k, len(agents) - 1)`` agents of ``agents`` other than ``owner`` with the highest
    ``C[owner, j]`` (ties: lowest id), best first; ``corr`` is ``[A, A]`` in ``agents``' order."""
    i = agents.index(owner)
    ranked = sorted((a for a in agents if a != owner), key=lambda a: (-corr[i, agents.index(a)], a))
    return tuple(ranked[:k])
