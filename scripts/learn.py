"""Acceptance run: target-only PILCO on the pendulum or the cart-pole over several seeds.

    python scripts/learn.py pendulum --seeds 0 1 2 3 4 5 6 7 8 9
    python scripts/learn.py cartpole --seeds 0 1 2 --iterations 150
    # pilco-matlab's cart-pole scenario, as the cart-pole experiments run it (README, "Cart-pole settings")
    python scripts/learn.py cartpole --restarts 3 --policy-form congp --squash gsat --method minimize \
        --trig-lengthscale 0.7 --noisy-input --reward-width 0.35355339 --out results/pilco_matlab_minimize

Writes ``results/learning_<env>.csv`` (one row per seed and episode; rows of finished seeds are kept)
and, while a seed runs, ``learning_<env>.seed<k>.ckpt`` after every finished episode, so that an
interrupted run continues the unfinished seed from its last finished episode (with the same rows as
an uninterrupted run) and prints the per-episode mean return with a 95%
confidence interval, the share of seeds that swung up and held the pole within the learned episodes,
and the wall time per seed.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from scipy import stats

import fleet_rl  # noqa: F401  (registers the environments)
from fleet_rl._malloc import keep_freed_memory
from fleet_rl.envs.fleet import ENV_IDS
from fleet_rl.fleet.agents import task_spec
from fleet_rl.fleet.checkpoint import drop_added_defaults, save_state  # atomic
from fleet_rl.fleet.results import atomic_write_text
from fleet_rl.pilco.loop import pilco
from fleet_rl.pilco.policy import FORMS
from fleet_rl.pilco.rollout import check_compiler
from fleet_rl.pilco.search import METHODS

log = logging.getLogger(__name__)

# flags added after checkpoints were committed: at these values they are left out of the settings
# (fleet_rl.fleet.checkpoint's rule for the Hydra config hash)
_ADDED_DEFAULTS = {"trig_lengthscale": 1.0, "noisy_input": False, "method": "lbfgs", "compile": False}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("env", choices=sorted(ENV_IDS))
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    parser.add_argument("--episodes", type=int, default=7)
    parser.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="L-BFGS iterations or minimize line searches (default 75 / 150 as PILCO)",
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--restarts", type=int, default=0, help="fresh policies tried when the search ends on a plateau"
    )
    parser.add_argument(
        "--plateau",
        type=float,
        default=0.01,
        help="expected return below which a search counts as stuck and --restarts are tried",
    )
    parser.add_argument("--num-basis", type=int, default=10, help="RBF policy basis functions (the paper: 10)")
    parser.add_argument("--squash", choices=["sin", "gsat"], default="sin")
    parser.add_argument("--policy-form", choices=list(FORMS), default="weights")
    parser.add_argument(
        "--method",
        choices=list(METHODS),
        default="lbfgs",
        help="policy search: torch's L-BFGS, pilco-matlab's minimize (BFGS; --iterations counts line searches), adam",
    )
    parser.add_argument(
        "--unit-steps", action="store_true", help="L-BFGS line searches start at the full step after the first"
    )
    parser.add_argument(
        "--trig-lengthscale", type=float, default=1.0, help="initial policy length-scale of sin/cos (pilco-matlab: 0.7)"
    )
    parser.add_argument(
        "--noisy-input",
        action="store_true",
        help="plan with half the GP noise variance added to the state the policy sees (pilco-matlab's propagate.m)",
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help=(
            "torch.compile the rollout steps (1.4-2.5x faster per step, equal to eager to rounding, 30-90 s to "
            "compile; opt-in: whether its runs learn as well as eager ones is not settled, see the README)"
        ),
    )
    parser.add_argument(
        "--reward-width", type=float, default=None, help="w of exp(-d^2/w^2) (default: the paper's 0.5)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("results"), help="one directory per setting: finished seeds there are kept"
    )
    args = parser.parse_args(argv)
    if args.compile:
        try:
            check_compiler()
        except ValueError as err:
            parser.error(
                str(err)
                .replace("optim.compile=true", "--compile")
                .replace("pass optim.compile=false", "drop --compile")
            )
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    keep_freed_memory()
    torch.set_num_threads(args.threads)
    iterations = args.iterations or (75 if args.env == "pendulum" else 150)
    width = {} if args.reward_width is None else {"reward_width": args.reward_width}
    path = args.out / f"learning_{args.env}.csv"
    done = pd.read_csv(path) if path.exists() else pd.DataFrame()
    settings = {k: v for k, v in vars(args).items() if k not in ("seeds", "threads", "out")}
    drop_added_defaults(settings, _ADDED_DEFAULTS)  # so that checkpoints written before these flags still resume
    for seed in args.seeds:
        if len(done) and seed in set(done["seed"]):
            continue
        env = gym.make(ENV_IDS[args.env], **width)
        spec = task_spec(args.env, env)  # the planner's pole length, action bound and width: the env's
        ckpt = args.out / f"learning_{args.env}.seed{seed}.ckpt"
        resume, before = _load_checkpoint(ckpt, settings)
        t0 = time.perf_counter()

        def save(snapshot, ckpt=ckpt, t0=t0, before=before):
            save_state(ckpt, {"settings": settings, "wall": before + time.perf_counter() - t0, **snapshot})

        rows = pilco(
            env,
            spec,
            episodes=args.episodes,
            iterations=iterations,
            seed=seed,
            restarts=args.restarts,
            plateau=args.plateau,
            num_basis=args.num_basis,
            squash=args.squash,
            policy_form=args.policy_form,
            unit_steps=args.unit_steps,
            method=args.method,
            trig_lengthscale=args.trig_lengthscale,
            noisy_input=args.noisy_input,
            compile=args.compile,
            resume=resume,
            on_episode=save,
        )
        wall = before + time.perf_counter() - t0
        frame = pd.DataFrame(
            [
                dict(
                    seed=seed,
                    episode=r.episode,
                    ret=r.ret,
                    predicted_return=r.predicted_return,
                    n_train=r.n_train,
                    held=r.extra["held"],
                    fit_seconds=r.fit_seconds,
                    policy_seconds=r.policy_seconds,
                    seed_wall=wall,
                )
                for r in rows
            ]
        )
        done = _save_seed(path, frame, seed)
        ckpt.unlink(missing_ok=True)
        print(f"seed {seed}: returns {np.round(frame['ret'].to_numpy(), 1).tolist()}, wall {wall:.0f} s")
    summarise(done, args.env)


def _load_checkpoint(path: Path, settings: dict) -> tuple[dict | None, float]:
    """The unfinished seed's snapshot at ``path`` and its wall time so far (``(None, 0.0)`` if none).

    Raises:
        SystemExit: the checkpoint was written with other settings (it is left in place).
    """
    if not path.exists():
        return None, 0.0
    state = torch.load(path, weights_only=False)
    if state.pop("settings") != settings:
        raise SystemExit(f"{path} was written with other settings; delete it or use another --out")
    if "trial" not in state:
        raise SystemExit(f"{path} was written by an older version of this script; move it away or use another --out")
    log.info("%s: resuming after episode %d", path, len(state["results"]) - 1)
    return state, float(state.pop("wall"))


def _save_seed(path, frame: pd.DataFrame, seed: int) -> pd.DataFrame:
    """Add one seed's rows to the CSV at ``path`` (atomically) and return the whole table.

    The file is read again just before writing, so processes that run disjoint ``--seeds`` into the
    same ``--out`` keep each other's rows.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    current = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=frame.columns)
    current = current[current["seed"] != seed]
    table = pd.concat([current, frame], ignore_index=True).sort_values(["seed", "episode"], kind="stable")
    atomic_write_text(path, table.to_csv(index=False))
    return table


def summarise(df: pd.DataFrame, env: str) -> None:
    """Print the per-episode mean return with 95% CI and the success rate."""
    print(f"{env}: {df['seed'].nunique()} seeds")
    for ep, g in df.groupby("episode"):
        r = g["ret"].to_numpy()
        half = stats.t.ppf(0.975, len(r) - 1) * r.std(ddof=1) / np.sqrt(len(r)) if len(r) > 1 else float("nan")
        print(f"  episode {ep}: return {r.mean():6.2f} ± {half:5.2f} (95% CI), held in {g['held'].mean():.0%}")
    learned = df[df["episode"] > 0].groupby("seed")["held"].any()
    walls = df.groupby("seed")["seed_wall"].first()
    print(
        f"  swung up and held within the learned episodes: {learned.sum()}/{len(learned)} seeds; "
        f"wall per seed {walls.mean():.0f} s (mean)"
    )


if __name__ == "__main__":
    main()
