"""Fit the dependent GP on simulated two-agent data and print the learned correlation.

python scripts/demo_fit.py [--rho 0.7] [--samples 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import torch

from fleet_rl import DependentGP
from fleet_rl.models.simulate import sample_icm


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="dependent-GP demo on simulated two-agent ICM data")
    parser.add_argument("--rho", type=float, default=0.7, help="true correlation between the two agents")
    parser.add_argument("--samples", type=int, default=100, help="samples per agent")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not -1.0 < args.rho < 1.0:
        parser.error(f"--rho must lie in (-1, 1), got {args.rho}")
    if args.samples < 2:
        parser.error(f"--samples must be at least 2, got {args.samples}")
    corr = torch.tensor([[1.0, args.rho], [args.rho, 1.0]], dtype=torch.float64)
    x, y, t = sample_icm(corr, args.samples, num_outputs=4, seed=args.seed)
    t0 = time.perf_counter()
    model = DependentGP(num_agents=2).fit(x, y, t)
    c = model.correlation.detach()
    print(f"fitted {x.shape[0]} samples, 4 outputs in {time.perf_counter() - t0:.2f} s")
    print(f"true correlation {args.rho:+.3f}, learned C[0,1] = {c[0, 1].item():+.3f}")
    print("learned C =\n", c.numpy().round(3))


if __name__ == "__main__":
    main()
