"""Exact moment matching of SE-kernel GP predictions at Gaussian inputs (design.md §3).

For an input ``x ~ N(m, S)`` and "training" set ``X [n, D]`` with weights ``beta_e [n]``:

.. math::

    q_{e,j} = \\alpha_e^2 |S\\Lambda_e^{-1} + I|^{-1/2} \\exp(-\\tfrac12 \\nu_j^\\top (S + \\Lambda_e)^{-1} \\nu_j),
    \\quad \\mu_e = \\sum_j \\beta_{e,j} q_{e,j},
    \\quad S^{-1}\\mathrm{Cov}[x, \\Delta_e] = \\sum_j \\beta_{e,j} q_{e,j} (S + \\Lambda_e)^{-1} \\nu_j,

    \\mathrm{Cov}[\\Delta_a, \\Delta_b] = \\beta_a^\\top Q^{ab} \\beta_b - \\mu_a\\mu_b
        + \\delta_{ab}\\,(\\alpha_a^2 c_{ii} - \\mathrm{tr}(K_a^{-1} Q^{aa})),

with ``Q^{ab}`` as in the design. The same formulas serve the dynamics GP (``beta = c ∘ K^{-1}y``,
``K^{-1} -> (c c^T) ∘ K^{-1}`` for agent ``i``), its FITC-sparse variant (inducing inputs in place of
``X``) and the RBF policy (a deterministic GP: no ``K^{-1}`` term and no prior-variance term).

Only the ``E(E+1)/2`` distinct output pairs are formed, and the ``[n, n]`` matrices ``Q^{ab}``
live only inside :class:`_PairContraction`, whose backward recomputes them: memory per rollout
step is ``O(E^2 n D)``, not ``O(E^2 n^2)``.

References:
    M. P. Deisenroth. Efficient reinforcement learning using Gaussian processes. KIT, 2010.
    J. Quiñonero-Candela, C. E. Rasmussen, A. R. Figueiras-Vidal, R. Murray-Smith. Prediction
    at an uncertain input for Gaussian processes and relevance vector machines. ICASSP 2003.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["PredictiveTerms", "moment_match", "pair_indices", "MomentMatchingError"]


class MomentMatchingError(FloatingPointError):
    """The input distribution or the result is not a valid Gaussian (NaN, inf, not PSD)."""


@dataclass
class PredictiveTerms:
    """What moment matching needs from a (possibly sparse, agent-weighted) SE-kernel GP.

    Attributes:
        inputs: ``[n, D]`` training (or inducing) inputs.
        beta: ``[E, n]`` weights (``c ∘ K^{-1} y`` for a dynamics GP, policy weights for an RBF policy).
        lengthscales: ``[E, D]``.
        signal_var: ``[E]`` alpha_e^2.
        k_inv: ``[E, n, n]`` weighted inverse (``(c c^T) ∘ K^{-1}``), or ``None`` for a deterministic
            GP (RBF policy): then neither the trace nor the prior-variance term is added.
        prior_scale: ``[E]`` ``C[i, i]`` (1 for a correlation matrix).
        noise_var: ``[E]`` noise added to the output variance when ``observation_noise`` is asked.
    """

    inputs: torch.Tensor
    beta: torch.Tensor
    lengthscales: torch.Tensor
    signal_var: torch.Tensor
    k_inv: torch.Tensor | None = None
    prior_scale: torch.Tensor | None = None
    noise_var: torch.Tensor | None = None


def pair_indices(e: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``E(E+1)/2`` output pairs ``(a, b)``, the ``E`` diagonal pairs first."""
    a = list(range(e))
    b = list(range(e))
    for i in range(e):
        for j in range(i + 1, e):
            a.append(i)
            b.append(j)
    return torch.tensor(a, device=device), torch.tensor(b, device=device)


class _PairContraction(torch.autograd.Function):
    """``beta_a^T Q beta_b`` and ``sum(K^{-1} ∘ Q)`` with ``Q = exp(u_j + v_k + 2 A_j·B_k)``.

    Shapes: ``u, v [B, P, n]``, ``A, Bm [B, P, n, D]``, ``wa, wb [B?, P, n]``, ``k_inv [E, n, n]``
    (the first ``E`` pairs are the diagonal ones) or ``None``. Returns ``[B, P]`` and ``[B, E]``.
    """

    @staticmethod
    def _q(u, v, a, bm):
        q = torch.matmul(a, bm.mT).mul_(2.0)
        q.add_(u.unsqueeze(-1)).add_(v.unsqueeze(-2))
        return q.exp_()

    @staticmethod
    def forward(ctx, u, v, a, bm, wa, wb, k_inv):
        q = _PairContraction._q(u, v, a, bm)  # [B, P, n, n]
        qwb = torch.matmul(q, wb.unsqueeze(-1)).squeeze(-1)  # [B, P, n]
        bqb = (wa * qwb).sum(-1)
        if k_inv is None:
            tr = u.new_zeros(u.shape[0], 0)
        else:
            e = k_inv.shape[0]
            tr = (q[:, :e] * k_inv).sum((-1, -2))
        ctx.save_for_backward(u, v, a, bm, wa, wb, k_inv)
        ctx.has_kinv = k_inv is not None
        return bqb, tr

    @staticmethod
    def backward(ctx, g_bqb, g_tr):
        u, v, a, bm, wa, wb, k_inv = ctx.saved_tensors
        q = _PairContraction._q(u, v, a, bm)
        wa_b = wa.expand(u.shape)
        wb_b = wb.expand(u.shape)
        d_wa = d_wb = None
        if ctx.needs_input_grad[4]:
            d_wa = g_bqb.unsqueeze(-1) * torch.matmul(q, wb_b.unsqueeze(-1)).squeeze(-1)
        if ctx.needs_input_grad[5]:
            d_wb = g_bqb.unsqueeze(-1) * torch.matmul(q.mT, wa_b.unsqueeze(-1)).squeeze(-1)
        # G = dL/dlogQ = Q ∘ (g1 wa wb^T + g2 K^{-1})
        outer = wa_b.unsqueeze(-1) * wb_b.unsqueeze(-2) * g_bqb[..., None, None]
        if ctx.has_kinv:
            e = k_inv.shape[0]
            outer[:, :e] += k_inv * g_tr[..., None, None]
        g = q.mul_(outer)
        d_u = g.sum(-1)
        d_v = g.sum(-2)
        d_a = 2.0 * torch.matmul(g, bm)
        d_b = 2.0 * torch.matmul(g.mT, a)
        if d_wa is not None and wa.dim() < u.dim():
            d_wa = d_wa.sum(0)
        if d_wb is not None and wb.dim() < u.dim():
            d_wb = d_wb.sum(0)
        return d_u, d_v, d_a, d_b, d_wa, d_wb, None


def moment_match(terms: PredictiveTerms, mean: torch.Tensor, cov: torch.Tensor, observation_noise: bool = False):
    """Exact predictive moments of the outputs at Gaussian inputs.

    Args:
        terms: the GP's :class:`PredictiveTerms`.
        mean: ``[B, D]`` input means.
        cov: ``[B, D, D]`` input covariances.
        observation_noise: add ``terms.noise_var`` to the output variances.

    Returns:
        ``(mu [B, E], sigma [B, E, E], v [B, D, E])`` where ``v = S^{-1} Cov[x, Δ]`` (PILCO's form,
        computed without inverting ``S``); ``Cov[x, Δ] = cov @ v``.
    """
    x, beta, ls, sf2 = terms.inputs, terms.beta, terms.lengthscales, terms.signal_var
    e, d = ls.shape
    dt = mean.dtype
    nu = x.unsqueeze(0) - mean.unsqueeze(1)  # [B, n, D]
    eye = torch.eye(d, dtype=dt)

    # ---- mean and input-output covariance, per output
    inv_ls = 1.0 / ls  # [E, D]
    scaled = nu.unsqueeze(1) * inv_ls[None, :, None, :]  # [B, E, n, D]  nu / l
    bmat = inv_ls[None, :, :, None] * cov.unsqueeze(1) * inv_ls[None, :, None, :] + eye  # [B, E, D, D]
    bchol, info = torch.linalg.cholesky_ex(bmat)
    if bool((info != 0).any()):
        raise MomentMatchingError("input covariance is not positive semi-definite (or not finite)")
    t = torch.cholesky_solve(scaled.mT, bchol).mT  # [B, E, n, D] = scaled B^{-1}
    expo = torch.exp(-0.5 * (scaled * t).sum(-1))  # [B, E, n]
    logdet_b = 2 * torch.log(torch.diagonal(bchol, dim1=-2, dim2=-1)).sum(-1)  # [B, E]
    c = sf2 * torch.exp(-0.5 * logdet_b)  # [B, E]
    lb = expo * beta.unsqueeze(0)  # [B, E, n]
    mu = c * lb.sum(-1)  # [B, E]
    tl = t * inv_ls[None, :, None, :]  # (S + Lambda)^{-1} nu   [B, E, n, D]
    v = (c.unsqueeze(-1) * (tl * lb.unsqueeze(-1)).sum(-2)).mT  # [B, D, E]

    # ---- output covariance over the distinct pairs
    pa, pb = pair_indices(e)
    il2 = inv_ls**2  # [E, D]
    r = cov.unsqueeze(1) * (il2[pa] + il2[pb])[None, :, None, :] + eye  # [B, P, D, D]  S (La^-1 + Lb^-1) + I
    # T = R^{-1} S / 2 (symmetric)
    tmat = 0.5 * torch.linalg.solve(r, cov.unsqueeze(1).expand_as(r))
    tmat = 0.5 * (tmat + tmat.mT)
    logdet_r = torch.linalg.slogdet(r)[1]  # [B, P]
    ii = nu.unsqueeze(1) * il2[None, pa, None, :]  # [B, P, n, D]  nu / la^2
    ij = nu.unsqueeze(1) * il2[None, pb, None, :]
    ka = -0.5 * (nu.unsqueeze(1) * ii).sum(-1)  # [B, P, n]
    kb = -0.5 * (nu.unsqueeze(1) * ij).sum(-1)
    ii_t = torch.matmul(ii, tmat)  # [B, P, n, D]
    u = ka + (ii_t * ii).sum(-1)
    vv = kb + (torch.matmul(ij, tmat) * ij).sum(-1)
    k_inv = terms.k_inv
    bqb, tr = _PairContraction.apply(u, vv, ii_t, ij, beta[pa], beta[pb], k_inv)
    scale = sf2[pa] * sf2[pb] * torch.exp(-0.5 * logdet_r)  # [B, P]
    pair_cov = scale * bqb - mu[:, pa] * mu[:, pb]
    sigma = mu.new_zeros(mean.shape[0], e, e)
    sigma = sigma.index_put((torch.arange(mean.shape[0])[:, None], pa[None], pb[None]), pair_cov)
    upper = pa != pb
    sigma = sigma.index_put(
        (torch.arange(mean.shape[0])[:, None], pb[upper][None], pa[upper][None]), pair_cov[:, upper]
    )
    if k_inv is not None:
        prior = sf2 * (terms.prior_scale if terms.prior_scale is not None else 1.0)
        sigma = sigma + torch.diag_embed(prior - scale[:, :e] * tr)
    if observation_noise and terms.noise_var is not None:
        sigma = sigma + torch.diag_embed(terms.noise_var.expand(mean.shape[0], e))
    return mu, sigma, v
