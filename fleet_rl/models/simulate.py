"""Draw multi-agent data from an intrinsic-coregionalisation (ICM) GP prior, for demos and tests."""

from __future__ import annotations

import torch

__all__ = ["sample_icm"]


def sample_icm(
    correlation: torch.Tensor,
    samples_per_agent: int,
    num_inputs: int = 2,
    num_outputs: int = 1,
    lengthscale: float = 0.5,
    noise_std: float = 0.05,
    shared_inputs: bool = True,
    seed: int = 0,
):
    """Sample ``f ~ GP(0, k_SE(x, x') C[i, i'])`` at uniform inputs in ``[-2, 2]^D`` plus noise.

    Args:
        correlation: ``[A, A]`` correlation between the agents.
        samples_per_agent: samples ``n`` of each agent.
        num_inputs: input dimension ``D``; num_outputs: independent draws ``E`` sharing C.
        lengthscale: SE lengthscale; noise_std: observation noise.
        shared_inputs: every agent observes the same inputs.
        seed: seed of the generator.

    Returns:
        ``inputs [A n, D]``, ``targets [A n, E]``, ``agents [A n]``.
    """
    c = torch.as_tensor(correlation, dtype=torch.float64)
    a = c.shape[0]
    g = torch.Generator().manual_seed(seed)
    if shared_inputs:
        x = (torch.rand(samples_per_agent, num_inputs, generator=g, dtype=torch.float64) * 4 - 2).repeat(a, 1)
    else:
        x = torch.rand(a * samples_per_agent, num_inputs, generator=g, dtype=torch.float64) * 4 - 2
    t = torch.arange(a).repeat_interleave(samples_per_agent)
    k = torch.exp(-0.5 * torch.cdist(x, x) ** 2 / lengthscale**2) * c[t][:, t]
    chol = torch.linalg.cholesky(k + 1e-8 * torch.eye(k.shape[0], dtype=torch.float64))
    f = chol @ torch.randn(k.shape[0], num_outputs, generator=g, dtype=torch.float64)
    return x, f + noise_std * torch.randn(f.shape, generator=g, dtype=torch.float64), t
