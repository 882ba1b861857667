"""The pieces of the PILCO loop (real episodes, GP training data, policy initialisation) and
:func:`pilco`, target-only PILCO of one environment: a random episode, then fit → optimise → run →
add samples, through the experiments' trial loop (:class:`fleet_rl.fleet.trial.Trial`).

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO. ICML 2011, Algorithm 1.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from fleet_rl._checks import rollout_device
from fleet_rl.pilco.policy import RBFPolicy
from fleet_rl.pilco.rollout import TaskSpec, augment_state

__all__ = ["Episode", "run_episode", "transitions", "make_policy", "pilco", "EpisodeResult"]

log = logging.getLogger(__name__)


@dataclass
class Episode:
    """One real episode: ``states [H + 1, S]`` (observed), ``actions [H, U]``, ``rewards [H]``."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())

    def held(self, steps: int = 10, threshold: float = 0.5) -> bool:
        """Swung up and held: the reward is >= ``threshold`` at each of the last ``steps`` steps.

        With the width-0.5 saturating reward, 0.5 means the tip is within 0.42 m of the target.
        """
        return bool(len(self.rewards) >= steps and (self.rewards[-steps:] >= threshold).all())


def run_episode(env, spec: TaskSpec, horizon: int, policy: RBFPolicy | None, rng: np.random.Generator, seed: int):
    """Run ``horizon`` steps with ``policy`` (uniform random actions in ±u_max when ``None``)."""
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [obs], [], []
    for _ in range(horizon):
        if policy is None:
            a = rng.uniform(-spec.u_max, spec.u_max, size=1)
        else:
            with torch.no_grad():
                z = augment_state(torch.as_tensor(obs, dtype=torch.float64), spec.angles)
                a = policy(z[list(spec.policy_inputs)].unsqueeze(0))[0].numpy()
        obs, r, _, _, _ = env.step(a)
        states.append(obs)
        actions.append(np.asarray(a, dtype=np.float64).reshape(-1))
        rewards.append(r)
    return Episode(np.array(states), np.array(actions), np.array(rewards))


def transitions(episodes: list[Episode], spec: TaskSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """GP training data of episodes: ``inputs [n, D]`` (selected augmented state + action), ``targets [n, S]``."""
    xs, ys = [], []
    for ep in episodes:
        s = torch.as_tensor(ep.states, dtype=torch.float64)
        z = augment_state(s[:-1], spec.angles)[:, list(spec.gp_inputs)]
        xs.append(torch.cat([z, torch.as_tensor(ep.actions, dtype=torch.float64)], -1))
        ys.append(s[1:] - s[:-1])
    return torch.cat(xs), torch.cat(ys)


def make_policy(
    spec: TaskSpec,
    num_basis: int,
    generator: torch.Generator,
    squash: str = "sin",
    form: str = "weights",
    trig_lengthscale: float = 1.0,
    noisy_input: bool = False,
) -> RBFPolicy:
    """An RBF policy with centres drawn from the start distribution's augmented state (as PILCO).

    ``squash``, ``form`` and ``noisy_input`` are :class:`~fleet_rl.pilco.policy.RBFPolicy`'s.
    ``trig_lengthscale`` is the initial length-scale of the policy's sin/cos inputs (the others
    start at 1; pilco-matlab starts sin/cos at 0.7).
    """
    chol = torch.linalg.cholesky(spec.start_cov)
    s = spec.start_mean + torch.randn(num_basis, spec.state_dim, generator=generator, dtype=torch.float64) @ chol.T
    centres = augment_state(s, spec.angles)[:, list(spec.policy_inputs)]
    trig = set(range(spec.state_dim, spec.aug_dim))
    lengthscales = torch.tensor(
        [trig_lengthscale if i in trig else 1.0 for i in spec.policy_inputs], dtype=torch.float64
    )
    return RBFPolicy(
        len(spec.policy_inputs),
        1,
        spec.u_max,
        num_basis,
        str(getattr(squash, "value", squash)),
        centres,
        generator,
        str(getattr(form, "value", form)),
        lengthscales,
        noisy_input,
    )


@dataclass
class EpisodeResult:
    """Per-episode record of :func:`pilco` (episode 0 is the random one)."""

    episode: int
    ret: float
    predicted_return: float | None
    n_train: int
    fit_seconds: float = 0.0
    policy_seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def pilco(
    env,
    spec: TaskSpec,
    episodes: int = 7,
    horizon: int = 40,
    iterations: int = 75,
    num_basis: int = 10,
    seed: int = 0,
    model_kwargs: dict | None = None,
    progress: bool | None = None,
    restarts: int = 0,
    plateau: float = 0.01,
    squash: str = "sin",
    policy_form: str = "weights",
    unit_steps: bool = False,
    method: str = "lbfgs",
    trig_lengthscale: float = 1.0,
    noisy_input: bool = False,
    compile: bool = False,
    device: str | None = None,
    resume: dict | None = None,
    on_episode: Callable[[dict], None] | None = None,
) -> list[EpisodeResult]:
    """Target-only PILCO of one environment: one random episode, then ``episodes`` learned ones.

    A thin wrapper over the experiments' trial loop (:class:`fleet_rl.fleet.trial.Trial`, a
    one-learner ``own`` trial, as ``+experiment=target_only`` runs it), with its seeding: the same
    ``seed`` and settings give the rows of that experiment's trial.

    Args:
        restarts: when the policy search ends with an expected return below ``plateau`` (a flat
            region of the saturating reward, where the gradient vanishes), optimise up to this many
            freshly initialised policies as well and keep the best (0: never).
        squash, policy_form, trig_lengthscale, noisy_input: the policy's squashing,
            parametrisation, initial sin/cos length-scale and noisy-input flag (:func:`make_policy`).
        unit_steps, method, compile: :func:`~fleet_rl.pilco.search.optimise_policy`'s line-search
            start, optimiser (``"lbfgs"``, ``"minimize"``: pilco-matlab's BFGS, or ``"adam"``) and
            compiled rollout steps.
        device: where the policy search's rollouts run (e.g. ``"cuda"``; default the CPU).
        on_episode: called after every finished episode (the random one included) with a snapshot
            of everything the loop needs to go on (``trial``: the trial's state; ``results``).
        resume: such a snapshot: the loop continues after its episode, and the rows equal an
            uninterrupted run's (the same arguments are the caller's to ensure).

    Returns:
        ``episodes + 1`` :class:`EpisodeResult` rows with the real and predicted returns.
    """
    from omegaconf import OmegaConf

    from fleet_rl.fleet.agents import FleetEnv
    from fleet_rl.fleet.sharing import DataSharing, Policies
    from fleet_rl.fleet.trial import Seeding, Trial, TrialSetup

    name = getattr(getattr(env, "spec", None), "id", None) or type(env).__name__
    model = {"_target_": "fleet_rl.models.DependentGP", **(model_kwargs or {}), "coupling": "pooled"}
    policy = {
        "_target_": "fleet_rl.pilco.loop.make_policy",
        "num_basis": num_basis,
        "squash": str(squash),
        "form": str(policy_form),
        "trig_lengthscale": trig_lengthscale,
        "noisy_input": noisy_input,
    }
    optim = {
        "method": str(method),
        "iterations": iterations,
        "lr": 0.01,
        "restarts": restarts,
        "plateau": plateau,
        "unit_steps": unit_steps,
        "compile": compile,
    }
    setup = TrialSetup(
        fleet=FleetEnv(str(name), [{}], [env], [spec]),
        learners=[0],
        policies=Policies.shared,
        data=DataSharing.own,
        model=OmegaConf.create(model),
        policy=OmegaConf.create(policy),
        optim=OmegaConf.create(optim),
        horizon=horizon,
        seeding=Seeding(seed, 0),
        progress=progress,
        device=rollout_device(device or "cpu"),
    )
    trial = Trial(setup)
    results: list[EpisodeResult] = []
    if resume is not None:
        trial.restore(resume["trial"])
        results = list(resume["results"])
    while trial.next_episode <= episodes:
        (row,), _ = trial.step()
        held = trial.data[0][-1].held()
        results.append(
            EpisodeResult(
                row["episode"],
                row["return"],
                row["predicted_return"],
                row["n_train"],
                row["fit_seconds"],
                row["policy_seconds"],
                {"held": held},
            )
        )
        if row["episode"] > 0:
            log.info("episode %d: return %.2f (predicted %.2f), n=%d", *(row[k] for k in _LOGGED))
        if on_episode is not None:
            on_episode({"trial": trial.snapshot(), "results": list(results)})
    return results


_LOGGED = ("episode", "return", "predicted_return", "n_train")
