"""Exact log marginal likelihood of the SE-ARD x C model with an analytic backward pass.

Autograd through a Cholesky factorisation and an ``[E, n, n]`` kernel build costs several
times the forward pass. Here the backward uses the classical identity

.. math::

    \\frac{\\partial \\log p(y)}{\\partial K} = \\tfrac12\\,(\\alpha\\alpha^\\top - K^{-1}),
    \\qquad \\alpha = K^{-1} y,

and reduces it to the hyperparameters without materialising per-dimension ``[n, n]`` tensors:
for ``W = dK ∘ K_f`` (``K_f`` the noise-free kernel),
``∂/∂ℓ_d = ℓ_d^{-3} Σ_{jk} W_jk (x_jd - x_kd)^2 = ℓ_d^{-3} (2 x_d^{2\\top} W 1 - 2 x_d^\\top W x_d)``.

References:
    C. E. Rasmussen and C. K. I. Williams. Gaussian Processes for Machine Learning, §5.4.1.
"""

from __future__ import annotations

import math

import torch

from fleet_rl.errors import NumericalError

__all__ = ["CholeskyError", "robust_cholesky", "se_ard", "exact_mll"]


class CholeskyError(NumericalError, RuntimeError):
    """A kernel matrix stayed not positive definite (or not finite) after the jitter escalations."""


def robust_cholesky(k: torch.Tensor, max_tries: int = 6) -> torch.Tensor:
    """Cholesky of ``[E, n, n]`` with bounded jitter escalation for the outputs that need it.

    The jitter starts at ``1e-10`` times the mean diagonal and grows x10 up to ``max_tries``
    times.

    Raises:
        CholeskyError: naming the output whose matrix is still not positive definite.
    """
    chol, info = torch.linalg.cholesky_ex(k)
    # a NaN anywhere in the lower triangle reaches the diagonal, so checking it suffices
    finite = torch.isfinite(torch.diagonal(chol, dim1=-2, dim2=-1)).all(-1)
    if bool((info == 0).all()) and bool(finite.all()):
        return chol
    chol = chol.clone()
    eye = torch.eye(k.shape[-1], dtype=k.dtype, device=k.device)
    for e in range(k.shape[0]):
        if info[e] == 0 and finite[e]:
            continue
        scale = k[e].diagonal().abs().mean().clamp(min=1e-300).item()
        jitter = 0.0
        for attempt in range(1, max_tries + 1):
            jitter = scale * 10.0 ** (attempt - 11)
            c, bad = torch.linalg.cholesky_ex(k[e] + jitter * eye)
            if bad == 0 and torch.isfinite(c.diagonal()).all():
                chol[e] = c
                break
        else:
            raise CholeskyError(
                f"Cholesky of the kernel matrix of output {e} failed after {max_tries} jitter escalations "
                f"(last jitter {jitter:.3g}); the data or hyperparameters are degenerate"
            )
    return chol


def se_ard(
    x1: torch.Tensor, x2: torch.Tensor | None, lengthscales: torch.Tensor, signal_var: torch.Tensor
) -> torch.Tensor:
    """SE-ARD kernel ``[E, n, m]`` for inputs ``x1 [n, D]``, ``x2 [m, D]`` (``None``: ``x1`` itself),
    lengthscales ``[E, D]`` and signal variances ``[E]``.

    .. math::
        k_e(x, x') = \\sigma_e^2 \\exp\\big(-\\tfrac12 (\\|a\\|^2 - 2 a^\\top b + \\|b\\|^2)\\big),
        \\qquad a = x / \\ell_e,\\ b = x' / \\ell_e

    The scaled inputs are first shifted by the mean of ``a`` (the kernel depends on ``a - b``
    only), which keeps the expansion's cancellation small for inputs far from the origin, as
    GPyTorch's ``sq_dist`` does. Where no gradient is recorded the matrix is built in place, with
    the same operations in the same order (so the same bits) and fewer ``[E, n, m]`` temporaries.
    """
    a = x1.unsqueeze(0) / lengthscales.unsqueeze(-2)  # [E, n, D]
    shift = a.mean(-2, keepdim=True)  # [E, 1, D]
    a = a - shift
    b = a if x2 is None else x2.unsqueeze(0) / lengthscales.unsqueeze(-2) - shift  # [E, m, D]
    sq_a = (a * a).sum(-1)
    sq_b = sq_a if x2 is None else (b * b).sum(-1)
    r2 = torch.baddbmm(sq_a.unsqueeze(-1), a, b.mT, alpha=-2.0)
    sf2 = signal_var[:, None, None]
    if r2.requires_grad or sf2.requires_grad:
        return torch.exp((r2 + sq_b.unsqueeze(-2)).clamp(min=0.0) * -0.5) * sf2
    return r2.add_(sq_b.unsqueeze(-2)).clamp_(min=0.0).mul_(-0.5).exp_().mul_(sf2)


class _ExactMLL(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, agents, y, lengthscales, signal_var, noise_var, corr, max_tries):
        kse = se_ard(x, None, lengthscales, signal_var)  # [E, n, n], in place (forward runs without grad)
        a = corr.shape[-1]
        pair = (agents.unsqueeze(-1) * a + agents.unsqueeze(-2)).flatten()  # [n * n] flat index into C
        ct = corr.flatten(-2).index_select(-1, pair).view(corr.shape[0], x.shape[0], x.shape[0])
        k = kse * ct
        n = x.shape[0]
        k.diagonal(dim1=-2, dim2=-1).add_(noise_var.unsqueeze(-1))
        chol = robust_cholesky(k, max_tries)
        del k
        alpha = torch.cholesky_solve(y.unsqueeze(-1), chol).squeeze(-1)  # [E, n]
        logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
        mll = -0.5 * (y * alpha).sum(-1) - 0.5 * logdet - 0.5 * n * math.log(2 * math.pi)
        ctx.save_for_backward(x, agents, lengthscales, signal_var, corr, chol, alpha, kse, ct)
        return mll.sum()

    @staticmethod
    def backward(ctx, grad):
        x, agents, ls, sf2, corr, chol, alpha, kse, ct = ctx.saved_tensors
        # g = dL/dK = (alpha alpha^T - K^{-1}) / 2, then reused in place for the products below
        g = torch.cholesky_inverse(chol)
        g.baddbmm_(alpha.unsqueeze(-1), alpha.unsqueeze(-2), beta=-1.0).mul_(0.5 * grad)  # [E, n, n]
        d_noise = torch.diagonal(g, dim1=-2, dim2=-1).sum(-1)
        gse = g.mul_(kse)  # dL/dK ∘ K_se
        onehot = torch.nn.functional.one_hot(agents, corr.shape[-1]).to(x.dtype)  # [n, A]
        d_corr = onehot.T @ gse @ onehot  # [E, A, A]
        w = gse.mul_(ct)  # dL/dK ∘ K_f
        d_sf2 = w.sum((-1, -2)) / sf2
        x = x - x.mean(0)  # the gradient depends on differences of inputs only (see se_ard)
        quad = (x.unsqueeze(0) * (w @ x)).sum(-2)  # [E, D]: x_d^T W x_d
        lin = (x * x).T.unsqueeze(0) @ w.sum(-1).unsqueeze(-1)  # [E, D, 1]: (x_d^2)^T W 1
        lin = lin.squeeze(-1)
        d_ls = (2 * lin - 2 * quad) / ls**3
        return None, None, None, d_ls, d_sf2, d_noise, d_corr, None


def exact_mll(
    x: torch.Tensor,
    agents: torch.Tensor,
    y: torch.Tensor,
    lengthscales: torch.Tensor,
    signal_var: torch.Tensor,
    noise_var: torch.Tensor,
    corr: torch.Tensor,
    max_tries: int = 6,
) -> torch.Tensor:
    """Exact log marginal likelihood summed over outputs.

    Args:
        x: ``[n, D]`` inputs; agents: ``[n]`` long; y: ``[E, n]`` targets.
        lengthscales: ``[E, D]``; signal_var, noise_var: ``[E]``;
        corr: ``[E, A, A]`` task matrices (expand a shared one).
        max_tries: jitter escalations of the Cholesky.

    Returns:
        a scalar, differentiable in the hyperparameters (not in ``x`` or ``y``).
    """
    return _ExactMLL.apply(x, agents, y, lengthscales, signal_var, noise_var, corr, max_tries)
