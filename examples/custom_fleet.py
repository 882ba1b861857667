"""A fleet of your own: environments from your parameters, a dependent GP over their samples.

Three pendulums of your choosing (here 0.8, 1.0 and 1.6 kg, one with a longer pole) act randomly
for one episode each; a :class:`~fleet_rl.DependentGP` over all their transitions learns how
similar their dynamics are (the learned ``C``), and target-only PILCO (:func:`fleet_rl.fleet.pilco`)
learns a policy for the first one. The same runs as an experiment with ``env.agents=[...]`` on the
command line (``python scripts/run.py +experiment=dependent_gp 'env.agents=[{mass:0.8},{mass:1.6}]'``).

    python examples/custom_fleet.py [--episodes 2] [--iterations 30]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from fleet_rl import DependentGP, make_fleet
from fleet_rl.fleet import make_fleet_env, pilco
from fleet_rl.pilco import run_episode, transitions

MEMBERS = [{"mass": 0.8}, {"mass": 1.0, "length": 1.2}, {"mass": 1.6}]


def main(argv=None) -> np.ndarray:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="learned PILCO episodes for member 0")
    parser.add_argument("--iterations", type=int, default=30, help="policy-search iterations per episode")
    parser.add_argument("--horizon", type=int, default=40)
    args = parser.parse_args(argv)

    envs = make_fleet("pendulum", MEMBERS)  # plain gymnasium environments, one per member
    print("members:", [(e.unwrapped.mass, e.unwrapped.length) for e in envs])
    fleet = make_fleet_env("pendulum", MEMBERS)  # the same, with each member's PILCO task spec
    rng = np.random.default_rng(0)
    xs, ys, agents = [], [], []
    for a, (env, spec) in enumerate(zip(fleet.envs, fleet.specs, strict=True)):
        episode = run_episode(env, spec, args.horizon, None, rng, seed=a)  # random actions
        x, y = transitions([episode], spec)
        xs.append(x)
        ys.append(y)
        agents.append(torch.full((len(x),), a, dtype=torch.long))
    model = DependentGP(num_agents=len(MEMBERS)).fit(torch.cat(xs), torch.cat(ys), torch.cat(agents))
    corr = model.correlation.detach().numpy()
    print("learned correlation between the members:\n", np.round(corr, 3))

    budget = {"episodes": args.episodes, "horizon": args.horizon, "iterations": args.iterations}
    rows = pilco(fleet.envs[0], fleet.specs[0], **budget)
    print("member 0, target-only PILCO returns per episode:", [round(r.ret, 2) for r in rows])
    fleet.close()
    return corr


if __name__ == "__main__":
    main()
