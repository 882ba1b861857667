"""The guards of ``experiment.data=guarded`` and ``guarded_returns``: share only where the evidence says so.

**Held-out likelihood** (``guarded``).

A learner ``i`` uses the other agents' samples at an episode only if a dependent GP over every
agent, fitted without ``i``'s held-out samples, predicts those samples better than ``i``'s own GP
fitted on the rest of ``i``'s samples does:

.. math::

    g_i = \\frac{1}{|H_i|} \\sum_{(x, y) \\in H_i} \\sum_e \\left[
        \\log \\mathcal{N}(y_e \\mid \\mu^{\\text{shared}}_e(x), \\sigma^{2, \\text{shared}}_e(x))
      - \\log \\mathcal{N}(y_e \\mid \\mu^{\\text{own}}_e(x), \\sigma^{2, \\text{own}}_e(x)) \\right],

with observation noise in both predictive variances; ``i`` shares where ``g_i > 0`` and learns
alone otherwise (ties go to alone). ``H_i`` is ``i``'s newest episode, or the second half of its
only episode at the first learned episode. The shared model leaves out every agent's held-out part
at once (one fit per episode serves every learner), so its evidence is, if anything, pessimistic.

**Expected returns** (``guarded_returns``). A better prediction need not make a better policy, so
this guard compares policies instead. Each learner ``i`` whose shared model covers others searches
two policies from its current one: ``pi_s`` through the dependent GP over every agent, and
``pi_o`` through its own GP (the ``independent`` strategy's model and search, with the same
restart seeds). It keeps ``pi_s`` only where its own GP expects more of it,

.. math::

    g_i = J_i^{\\text{own}}(\\pi_s) - J_i^{\\text{own}}(\\pi_o) > 0,

with ``J^own`` the expected return of a policy's rollout through ``i``'s own GP (``-inf`` where
that rollout is not a valid Gaussian); else it runs ``pi_o``, the policy it would have run alone
from the same data. ``g_i`` is the row's ``guard_gain`` (in units of return). The cost is a second
policy search per learner, side by side with the first.

References:
    The paper's future work asks for evidence of which agents' samples help; a held-out predictive
    likelihood is the standard such evidence for GP models (Rasmussen and Williams, *Gaussian
    Processes for Machine Learning*, 2006, §5.4.2, leave-out predictive probability). Keeping a
    candidate policy only where it improves on the incumbent by the learner's own estimate is the
    safe-improvement idea of conservative policy iteration (Kakade and Langford, ICML 2002).
"""

from __future__ import annotations

import math

import torch

from fleet_rl._checks import as_float64
from fleet_rl.pilco.episodes import Episode, transitions
from fleet_rl.pilco.rollout import TaskSpec

__all__ = ["holdout_split", "heldout_log_likelihood", "guard_shares"]


def holdout_split(episodes: list[Episode], spec: TaskSpec) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple]:
    """``((x_train [n, D], y_train [n, E]), (x_held [h, D], y_held [h, E]))`` of one agent's episodes.

    The held-out part is the newest episode; with a single episode, the second half of its transitions.

    Raises:
        ValueError: where there are no transitions to split.
    """
    if len(episodes) >= 2:
        return transitions(episodes[:-1], spec), transitions(episodes[-1:], spec)
    x, y = transitions(episodes, spec)
    if len(x) < 2:
        raise ValueError(f"the guard needs at least two transitions of the learner, got {len(x)}")
    half = len(x) // 2
    return (x[:half], y[:half]), (x[half:], y[half:])


def heldout_log_likelihood(model, agent: int, x: torch.Tensor, y: torch.Tensor) -> float:
    """Mean over the rows of ``x [h, D]`` of the log predictive density of ``y [h, E]`` (summed
    over outputs) under ``model``'s process of ``agent`` (model order), observation noise included.

    Raises:
        ValueError: ``x`` holds no rows, or ``y`` is not a finite ``[h, E]``.
    """
    y = as_float64(y, "y", ndim=2)
    if len(x) == 0:
        raise ValueError("heldout_log_likelihood needs at least one held-out row")
    mean, var = model.predict(x, agent, observation_noise=True)
    if y.shape != mean.shape:
        raise ValueError(f"y must be {list(mean.shape)} (a row per row of x, a column per output), got {list(y.shape)}")
    var = var.clamp_min(torch.finfo(var.dtype).tiny)
    log_density = -0.5 * ((y - mean) ** 2 / var + var.log() + math.log(2 * math.pi))
    return float(log_density.sum(-1).mean())


def guard_shares(gain: float) -> bool:
    """Whether a learner shares, given its held-out gain ``g_i`` (nats per transition); not a finite
    gain, or no gain, means alone."""
    return math.isfinite(gain) and gain > 0.0
