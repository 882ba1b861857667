"""The dependent GP's posterior for moment matching: the exact factorisation, FITC's, and the
agent-weighted terms that :func:`~fleet_rl.models.moments.moment_match` takes.

For the training kernel ``K_e`` (noise included) of output ``e``, the exact posterior is the
Cholesky factor, ``beta_e = K_e^{-1} y_e`` and ``K_e^{-1}``. FITC (Snelson and Ghahramani, 2006)
replaces the ``n`` training inputs by ``M`` inducing ones, a seeded random subset of them with their
agent labels:

.. math::

    \\beta = \\Sigma^{-1} K_{mn} \\Lambda^{-1} y, \\qquad K^{-1} \\to K_{mm}^{-1} - \\Sigma^{-1}, \\qquad
    \\Sigma = K_{mm} + K_{mn} \\Lambda^{-1} K_{nm}, \\quad \\Lambda = \\mathrm{diag}(K_{nn} - Q_{nn}) + \\sigma^2 I,

where ``K_mm`` carries the ridge ``inducing_jitter * alpha_e^2 I``. With every training point
inducing and no ridge, this is the exact GP.

A prediction for agent ``i`` weights training (or inducing) point ``j`` by ``c_j = C[i, t_j]``:
``beta~ = c ∘ beta`` and ``K~^{-1} = (c c^T) ∘ K^{-1}`` (:func:`agent_terms`).

References:
    E. Snelson and Z. Ghahramani. Sparse Gaussian processes using pseudo-inputs. NeurIPS 2006.
    M. P. Deisenroth. Efficient reinforcement learning using Gaussian processes. KIT, 2010.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fleet_rl.models.exact_mll import se_ard
from fleet_rl.models.moments import PredictiveTerms

__all__ = ["Posterior", "kernel_matrix", "exact_posterior", "fitc_posterior", "agent_terms", "predict"]


@dataclass(frozen=True)
class Posterior:
    """Factorisation of the training kernel, per output ``e``.

    Attributes:
        chol: ``[E, n, n]`` lower Cholesky factor of ``K_e + (sigma_e^2 + jitter) I``.
        beta: ``[E, n]`` weights ``K_e^{-1} y_e``.
        k_inv: ``[E, n, n]`` inverse kernel matrices ``K_e^{-1}``.
    """

    chol: torch.Tensor
    beta: torch.Tensor
    k_inv: torch.Tensor


def kernel_matrix(model, x1: torch.Tensor, t1: torch.Tensor, x2=None, t2=None) -> torch.Tensor:
    """``[E, n, m]`` noise-free kernel ``k_e([x1, t1], [x2, t2]) = SE-ARD_e(x1, x2) * C_e[t1, t2]`` of
    ``model`` (a :class:`~fleet_rl.models.DependentGP`) for inputs ``x1 [n, D]``, ``x2 [m, D]`` and
    their agent labels ``t1 [n]``, ``t2 [m]`` (``x2 = None``: ``x1, t1`` themselves), with the
    model's hyperparameters as they are (not detached).

    Every kernel matrix of the model's posterior (exact, FITC, predictions) is built here, with the
    same SE-ARD as its marginal likelihood (:func:`~fleet_rl.models.exact_mll.se_ard`).
    """
    e, a = model.num_outputs, model.num_agents
    corr = model.task_kernel.covar_matrix.expand(e, a, a)
    t2 = t1 if x2 is None else t2
    e_idx = torch.arange(e)[:, None, None]
    c = corr[e_idx, t1[None, :, None], t2[None, None, :]]
    return se_ard(x1, x2, model.lengthscales, model.signal_variances) * c


def exact_posterior(model) -> Posterior:
    """The exact factorisation of ``model``'s (a :class:`~fleet_rl.models.DependentGP`) noisy
    training kernel: ``chol [E, n, n]``, ``beta [E, n]``, ``k_inv [E, n, n]``."""
    with torch.no_grad():
        k = kernel_matrix(model, model.train_inputs, model.train_agents)
        k.diagonal(dim1=-2, dim2=-1).add_(model.noise_variances.unsqueeze(-1))
        chol = model._cholesky(k)
        y = model.train_targets.mT.unsqueeze(-1)
        beta = torch.cholesky_solve(y, chol).squeeze(-1)
        eye = torch.eye(chol.shape[-1], dtype=chol.dtype).expand_as(chol)
        k_inv = torch.cholesky_solve(eye, chol)
    return Posterior(chol=chol, beta=beta, k_inv=k_inv)


def inducing_subset(n: int, num_inducing: int, seed: int) -> torch.Tensor:
    """``[min(num_inducing, n)]`` sorted indices of a seeded random subset of ``n`` training points."""
    g = torch.Generator().manual_seed(seed)
    return torch.randperm(n, generator=g)[: min(num_inducing, n)].sort().values


def fitc_posterior(model, inducing: torch.Tensor, inducing_jitter: float) -> tuple[torch.Tensor, Posterior]:
    """FITC's factorisation of ``model`` on the training points ``inducing [M]`` (indices):
    ``(inducing, Posterior(chol [E, M, M], beta [E, M], k_inv [E, M, M]))``, ``k_inv`` being
    ``K_mm^{-1} - Σ^{-1}``, with the ridge ``inducing_jitter * alpha_e^2`` on ``K_mm``."""
    inducing = torch.as_tensor(inducing).long()
    with torch.no_grad():
        x, t = model.train_inputs, model.train_agents
        e = model.num_outputs
        corr = model.task_kernel.covar_matrix.detach().expand(e, model.num_agents, model.num_agents)
        sf2, sn2 = model.signal_variances.detach(), model.noise_variances.detach()
        z, tz = x[inducing], t[inducing]
        kmm = kernel_matrix(model, z, tz)
        kmm = kmm + torch.diag_embed((inducing_jitter * sf2)[:, None].expand(-1, len(inducing)))
        kmn = kernel_matrix(model, z, tz, x, t)
        lm = model._cholesky(kmm)
        v = torch.linalg.solve_triangular(lm, kmn, upper=False)  # [E, M, n]
        knn = sf2[:, None] * corr[torch.arange(e)[:, None], t[None, :], t[None, :]]
        lam = (knn - (v * v).sum(-2)).clamp(min=0.0) + sn2[:, None]  # [E, n]
        a = torch.eye(len(inducing), dtype=x.dtype) + (v / lam.unsqueeze(-2)) @ v.mT
        la = model._cholesky(a)
        y = model.train_targets.mT  # [E, n]
        w = torch.cholesky_solve(((v / lam.unsqueeze(-2)) @ y.unsqueeze(-1)), la)  # A^{-1} V Λ^{-1} y
        beta = torch.linalg.solve_triangular(lm.mT, w, upper=True).squeeze(-1)  # [E, M]
        eye = torch.eye(len(inducing), dtype=x.dtype).expand_as(a)
        mid = eye - torch.cholesky_solve(eye, la)  # I - A^{-1}
        lm_inv = torch.linalg.solve_triangular(lm, eye, upper=False)
        k_inv = lm_inv.mT @ mid @ lm_inv
    return inducing, Posterior(chol=lm, beta=beta, k_inv=0.5 * (k_inv + k_inv.mT))


def agent_terms(model, agent: int, inducing: torch.Tensor | None, post: Posterior) -> PredictiveTerms:
    """The moment-matching terms of ``agent``'s process from ``post`` (exact where ``inducing`` is
    ``None``, else FITC's on those training points); every tensor detached."""
    with torch.no_grad():
        e = model.num_outputs
        corr = model.task_kernel.covar_matrix.detach().expand(e, model.num_agents, model.num_agents)
        agents = model.train_agents if inducing is None else model.train_agents[inducing]
        inputs = model.train_inputs.detach() if inducing is None else model.train_inputs.detach()[inducing]
        c = corr[:, agent, :][:, agents]  # [E, n]
        return PredictiveTerms(
            inputs=inputs,
            beta=c * post.beta,
            lengthscales=model.lengthscales.detach(),
            signal_var=model.signal_variances.detach(),
            k_inv=c.unsqueeze(-1) * post.k_inv * c.unsqueeze(-2),
            prior_scale=corr[:, agent, agent],
            noise_var=model.noise_variances.detach(),
        )


def predict(model, x: torch.Tensor, agents: torch.Tensor, observation_noise: bool, chunk: int):
    r"""The exact posterior of each output at deterministic inputs ``x [m, D]`` for the agents
    ``agents [m]``, from the cached factorisation: ``(mean [m, E], var [m, E])``.

    .. math::
        \mu_e(x) = k_e(x)^\top \beta_e, \qquad
        \sigma_e^2(x) = \alpha_e^2 C_e[i, i] - \|L_e^{-1} k_e(x)\|^2 \;(+\, \sigma_{n,e}^2)

    ``chunk`` test points at a time keep the ``[E, n, chunk]`` cross-kernel small.
    """
    post = model.posterior()
    e, a = model.num_outputs, model.num_agents
    means, variances = [], []
    with torch.no_grad():
        corr = model.task_kernel.covar_matrix.expand(e, a, a)
        sf2 = model.signal_variances
        for xc, ac in zip(x.split(chunk), agents.split(chunk), strict=True):
            ks = kernel_matrix(model, model.train_inputs, model.train_agents, xc, ac)  # [E, n, c]
            means.append((post.beta.unsqueeze(-2) @ ks).squeeze(-2))
            v = torch.linalg.solve_triangular(post.chol, ks, upper=False)
            var = sf2[:, None] * corr[torch.arange(e)[:, None], ac[None, :], ac[None, :]] - (v * v).sum(-2)
            if observation_noise:
                var = var + model.noise_variances[:, None]
            variances.append(var)
    return torch.cat(means, -1).mT, torch.cat(variances, -1).mT.clamp(min=0.0)
