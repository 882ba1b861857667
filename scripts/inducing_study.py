"""FITC's inducing-input count on a fleet's own data (the evidence for ``+experiment=fleet``'s
``model.num_inducing``; docs/usage.md, "The fleet experiment"). Not a benchmark: it prints expected
returns, and the seconds each search took.

python scripts/inducing_study.py --run DIR [--agents 0 7] [--m 300 150 100] [--threads 1]

DIR is a finished ``+experiment=fleet`` run directory of ``scripts/run.py``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch


def study(args) -> None:
    """FITC's inducing-input count on a fleet's own data: policy searches through FITC with each
    ``M`` of ``--m``, and every found policy's expected return under the exact GP, under each ``M``
    and under two more inducing subsets of the largest ``M``; then its return in the member's
    environment (5 starts). The data are the first trial's samples of a finished ``+experiment=fleet``
    run (``--run``), the model the dependent GP over every member, fitted as the run fits it (the
    run's own configuration, ``.hydra/config.yaml``)."""
    import numpy as np
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from fleet_rl.experiments.checkpoint import load_samples
    from fleet_rl.experiments.runner import fleet_members
    from fleet_rl.fleet.agents import make_fleet_env
    from fleet_rl.pilco import expected_return, optimise_with_restarts, run_episode, transitions

    torch.set_num_threads(args.threads)
    saved = Path(args.run) / ".hydra" / "config.yaml"
    if not saved.is_file():
        raise SystemExit(f"inducing_study.py: no {saved}: --run must be a run directory of scripts/run.py")
    cfg = OmegaConf.load(saved)
    members = fleet_members(cfg)
    fleet = make_fleet_env(cfg.env.name, members, cfg.env.get("common"))
    episodes = load_samples(args.run)[0]["episodes"]
    parts = [(*transitions(eps, fleet.specs[a]), a) for a, eps in sorted(episodes.items())]
    x, y = torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
    t = torch.cat([torch.full((len(p[0]),), p[2]) for p in parts])
    model = instantiate(cfg.model, _partial_=True)(num_agents=len(members), coupling="dependent").fit(x, y, t)
    make_policy = instantiate(cfg.policy, _partial_=True)
    method = str(getattr(cfg.optim.method, "value", cfg.optim.method))
    top = max(args.m)
    print(f"inducing: {args.run}, n = {len(x)} samples of {len(episodes)} members, horizon {cfg.horizon}")

    def terms(agent, m=None, seed=0):
        if m is None:
            return model.predictive_terms(agent, sparse=False)
        return model.predictive_terms(agent, sparse=True, num_inducing=m, inducing_seed=seed)

    for agent in args.agents:
        spec = fleet.specs[agent]
        fresh = torch.Generator().manual_seed(100 + agent)
        for m_search in args.m:
            policy = make_policy(spec=spec, generator=torch.Generator().manual_seed(agent))
            t0 = time.perf_counter()
            value = optimise_with_restarts(
                policy,
                terms(agent, m_search),
                spec,
                cfg.horizon,
                lambda spec=spec, fresh=fresh: make_policy(spec=spec, generator=fresh),
                cfg.optim.restarts,
                cfg.optim.plateau,
                iterations=cfg.optim.iterations,
                method=method,
            )
            seconds = time.perf_counter() - t0
            with torch.no_grad():
                under = {"exact": expected_return(policy, terms(agent), spec, cfg.horizon)}
                under.update({f"M={m}": expected_return(policy, terms(agent, m), spec, cfg.horizon) for m in args.m})
                under.update(
                    {
                        f"M={top} seed {s}": expected_return(policy, terms(agent, top, s), spec, cfg.horizon)
                        for s in (1, 2)
                    }
                )
            real = [
                run_episode(fleet.envs[agent], spec, cfg.horizon, policy, None, 1000 + s).rewards.sum()
                for s in range(5)
            ]
            print(
                f"  member {agent}, searched with M={m_search}: V {value:.3f} ({seconds:.0f} s); V under "
                + ", ".join(f"{k} {float(v):.3f}" for k, v in under.items())
                + f"; in the environment {np.mean(real):.2f} ± {np.std(real):.2f}",
                flush=True,
            )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", required=True, help="a finished +experiment=fleet run directory (its first trial)")
    parser.add_argument("--agents", type=int, nargs="+", default=[0, 7], help="members to search for")
    parser.add_argument("--m", type=int, nargs="+", default=[300, 150, 100], help="inducing-input counts")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    if min(args.agents) < 0 or min(args.m) < 1 or args.threads < 1:
        parser.error("--agents must be >= 0, --m and --threads >= 1")
    study(args)


if __name__ == "__main__":
    main()
