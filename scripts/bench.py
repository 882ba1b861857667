"""Benchmarks of fleet_rl (speed and memory; not tests).

python scripts/bench.py fit        # dependent-GP fit: 5 agents, 4 outputs, 1,500 samples
"""

from __future__ import annotations

import argparse
import time

import torch

from fleet_rl import DependentGP
from fleet_rl.models.simulate import sample_icm


def bench_fit(args) -> None:
    torch.set_num_threads(args.threads)
    a = 5
    g = torch.Generator().manual_seed(0)
    m = torch.randn(a, a, generator=g, dtype=torch.float64)
    cov = m @ m.T + a * torch.eye(a, dtype=torch.float64)
    d = cov.diagonal().sqrt()
    corr = cov / d[:, None] / d[None, :]
    x, y, t = sample_icm(corr, args.n // a, num_inputs=5, num_outputs=4, lengthscale=1.0, shared_inputs=False)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        model = DependentGP(a, fit_iterations=args.iterations).fit(x, y, t)
        times.append(time.perf_counter() - t0)
    err = (model.correlation.detach() - corr).abs().max().item()
    print(
        f"fit: {a} agents, 4 outputs, {x.shape[0]} samples, {args.iterations} L-BFGS iterations, "
        f"{args.threads} threads: best {min(times):.2f} s, mean {sum(times) / len(times):.2f} s "
        f"(target <= 30 s); max |C_hat - C| = {err:.3f}"
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fit", help="time DependentGP.fit")
    p.add_argument("--n", type=int, default=1500)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(func=bench_fit)
    args = parser.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
