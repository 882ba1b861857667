"""Exact Gaussian moments of sines: trig augmentation of angles and action squashing.

For ``z ~ N(m, S)``:

.. math::

    \\mathbb E[\\sin z_k] = e^{-S_{kk}/2} \\sin m_k, \\qquad
    \\mathbb E[\\sin z_a \\sin z_b] = \\tfrac12\\big(e^{-(S_{aa}+S_{bb}-2S_{ab})/2}\\cos(m_a-m_b)
        - e^{-(S_{aa}+S_{bb}+2S_{ab})/2}\\cos(m_a+m_b)\\big),

and, by Stein's lemma, ``Cov[z, sin z_k] = S[:, k] e^{-S_kk/2} cos m_k``. Every function returns
PILCO's ``v = S^{-1} Cov[input, output]`` form so that cross-covariances chain without inverting
``S``: ``Cov[y, output] = Cov[y, input] @ v`` for any ``y`` jointly Gaussian with the input.

``cos θ = sin(θ + π/2)`` makes the trig augmentation a special case (pilco-matlab ``gTrig``); the
sine squashing ``u = u_max sin(ũ)`` is another (``gSin``), and ``gSat``'s
``u_max (9 sin ũ + sin 3ũ) / 8`` a linear combination of two.

References:
    M. P. Deisenroth. Efficient reinforcement learning using Gaussian processes. KIT, 2010, App. A.
"""

from __future__ import annotations

import math

import torch

__all__ = ["sin_moments", "trig_moments", "squash_moments"]


def sin_moments(mean: torch.Tensor, cov: torch.Tensor):
    """Moments of ``sin z`` for ``z ~ N(mean [B, K], cov [B, K, K])``.

    Returns:
        ``(mean [B, K], cov [B, K, K], v [B, K, K])`` with ``Cov[z, sin z] = cov @ v``.
    """
    var = torch.diagonal(cov, dim1=-2, dim2=-1)  # [B, K]
    e1 = torch.exp(-0.5 * var)
    m = e1 * torch.sin(mean)
    vsum = var.unsqueeze(-1) + var.unsqueeze(-2)
    minus = torch.exp(-0.5 * (vsum - 2 * cov)) * torch.cos(mean.unsqueeze(-1) - mean.unsqueeze(-2))
    plus = torch.exp(-0.5 * (vsum + 2 * cov)) * torch.cos(mean.unsqueeze(-1) + mean.unsqueeze(-2))
    s = 0.5 * (minus - plus) - m.unsqueeze(-1) * m.unsqueeze(-2)
    v = torch.diag_embed(e1 * torch.cos(mean))
    return m, s, v


def trig_moments(mean: torch.Tensor, cov: torch.Tensor, index: int):
    """Moments of ``(sin x_i, cos x_i)`` for ``x ~ N(mean [B, D], cov [B, D, D])``.

    Returns:
        ``(mean [B, 2], cov [B, 2, 2], v [B, D, 2])`` with ``Cov[x, (sin, cos)] = cov @ v``.
    """
    d = mean.shape[-1]
    if not -d <= index < d:
        raise ValueError(f"angle index {index} out of range for {d} dimensions")
    mi = mean[..., index]
    vi = cov[..., index, index]
    zm = torch.stack([mi, mi + 0.5 * math.pi], -1)
    zs = vi[..., None, None].expand(*vi.shape, 2, 2)
    m, s, vz = sin_moments(zm, zs)
    # z = (x_i, x_i + pi/2) = J x with J = (e_i, e_i)^T, so v = J^T v_z
    e_i = torch.zeros(d, 1, dtype=mean.dtype, device=mean.device)
    e_i[index] = 1.0
    v = e_i * torch.diagonal(vz, dim1=-2, dim2=-1).unsqueeze(-2)  # [B, D, 2]
    return m, s, v


def squash_moments(mean: torch.Tensor, cov: torch.Tensor, u_max: torch.Tensor | float, kind: str = "sin"):
    """Moments of the squashed action for ``ũ ~ N(mean [B, U], cov [B, U, U])``.

    Args:
        kind: ``"sin"`` for ``u_max sin(ũ)``, ``"gsat"`` for ``u_max (9 sin ũ + sin 3ũ) / 8``.

    Returns:
        ``(mean [B, U], cov [B, U, U], v [B, U, U])`` with ``Cov[ũ, u] = cov @ v``.
    """
    u_max = torch.as_tensor(u_max, dtype=mean.dtype, device=mean.device).expand(mean.shape[-1])
    if kind == "sin":
        m, s, v = sin_moments(mean, cov)
        return u_max * m, u_max[:, None] * s * u_max[None, :], v * u_max[None, :]
    if kind != "gsat":
        raise ValueError(f"squashing must be 'sin' or 'gsat', got {kind!r}")
    u = mean.shape[-1]
    eye = torch.eye(u, dtype=mean.dtype, device=mean.device)
    lin = torch.cat([eye, 3 * eye], 0)  # [2U, U]
    comb = torch.cat([9 / 8 * torch.diag(u_max), 1 / 8 * torch.diag(u_max)], 1)  # [U, 2U]
    zm = mean @ lin.T
    zs = lin @ cov @ lin.T
    m, s, vz = sin_moments(zm, zs)
    return m @ comb.T, comb @ s @ comb.T, lin.T @ vz @ comb.T
