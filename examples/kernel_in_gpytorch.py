"""The spherical coregionalisation kernel as a drop-in for GPyTorch's ``IndexKernel``.

A Hadamard multitask GP in plain GPyTorch (as in GPyTorch's "Hadamard Multitask GP Regression"
tutorial), with ``SphericalCoregionalizationKernel`` where the tutorial has ``IndexKernel``: two
tasks observe correlated functions at different inputs; the marginal likelihood learns their
correlation, which the kernel keeps a valid correlation matrix (unit diagonal, PSD) throughout.

    python examples/kernel_in_gpytorch.py [--iterations 100] [--n 60]
"""

from __future__ import annotations

import argparse
import math

import gpytorch
import torch

from fleet_rl import SphericalCoregionalizationKernel


class HadamardGP(gpytorch.models.ExactGP):
    """``f(x, i)`` with kernel ``k_RBF(x, x') · C[i, i']``: inputs ``x [n, 1]`` and task indices ``i [n, 1]``."""

    def __init__(self, x, i, y, likelihood, num_tasks: int):
        super().__init__((x, i), y, likelihood)
        self.mean_module = gpytorch.means.ConstantMean()
        self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())
        self.task_covar_module = SphericalCoregionalizationKernel(num_tasks)  # instead of IndexKernel(num_tasks)

    def forward(self, x, i):
        covar = self.covar_module(x).mul(self.task_covar_module(i))
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), covar)


def main(argv=None) -> float:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--n", type=int, default=60, help="samples per task")
    args = parser.parse_args(argv)

    torch.manual_seed(0)
    x0, x1 = torch.rand(args.n, 1, dtype=torch.float64), torch.rand(args.n, 1, dtype=torch.float64)
    y0 = torch.sin(2 * math.pi * x0[:, 0]) + 0.1 * torch.randn(args.n, dtype=torch.float64)
    y1 = 0.9 * torch.sin(2 * math.pi * x1[:, 0]) + 0.1 * torch.randn(args.n, dtype=torch.float64)  # a similar task
    x = torch.cat([x0, x1])
    i = torch.cat([torch.zeros(args.n, 1), torch.ones(args.n, 1)]).long()
    y = torch.cat([y0, y1])

    likelihood = gpytorch.likelihoods.GaussianLikelihood().double()
    model = HadamardGP(x, i, y, likelihood, num_tasks=2).double()
    model.train()
    likelihood.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1)
    for _ in range(args.iterations):
        optimizer.zero_grad()
        loss = -mll(model(x, i), y)
        loss.backward()
        optimizer.step()

    corr = model.task_covar_module.correlation.detach()
    model.eval()
    with torch.no_grad():
        test = torch.linspace(0, 1, 5, dtype=torch.float64).unsqueeze(-1)
        mean = model(test, torch.zeros(5, 1, dtype=torch.long)).mean
    print(f"learned correlation C[0, 1] = {corr[0, 1].item():.3f} (diagonal {corr.diagonal().tolist()})")
    print("task 0 posterior mean at x = 0, 0.25, ..., 1:", [round(v, 2) for v in mean.tolist()])
    return float(corr[0, 1])


if __name__ == "__main__":
    main()
