"""The PILCO loop: one fleet learning run (a *trial*), PILCO generalised to several agents sharing
samples (:class:`Trial`), and its single-agent form (:func:`pilco`).

Episode 0 is random for every learner. Then, at each episode ``k >= 1``:

1. for every policy: choose the samples its model sees (:mod:`fleet_rl.fleet.sharing`) and fit the
   :class:`~fleet_rl.models.DependentGP` (one fit per distinct choice; each model continues from
   the hyperparameters it had at its previous episode, as pilco-matlab's ``trainDynModel`` keeps
   its ``dynmodel``, and every policy search starts from the previous policy); then optimise every policy
   through the process of the agent it belongs to (``model.predictive_terms(agent)``), the
   policies side by side in lockstep (:func:`~fleet_rl.pilco.lockstep.lockstep_map`);
2. every learner runs its policy once in its own environment and adds the samples to its data.

The experiments (``docs/design.md``, "Experiments") are configurations of this loop (see
:mod:`fleet_rl.experiments.config`); a fleet agent's pre-training is a one-learner ``own`` trial.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from fleet_rl._checks import rollout_device
from fleet_rl.fleet.agents import FleetEnv
from fleet_rl.fleet.guard import guard_shares, heldout_log_likelihood, holdout_split
from fleet_rl.fleet.sharing import (
    DataSharing,
    Policies,
    candidate_agents,
    correlation_matrix,
    most_similar,
    top_partners,
)
from fleet_rl.fleet.state import episodes_from_state, episodes_to_state, module_state, rng_state, set_rng_state
from fleet_rl.models.dependent_gp import Coupling
from fleet_rl.models.moments import MomentMatchingError
from fleet_rl.pilco.episodes import Episode, run_episode, transitions
from fleet_rl.pilco.lockstep import Request, evaluate_returns, lockstep_map
from fleet_rl.pilco.rollout import TaskSpec
from fleet_rl.pilco.search import SearchReport, optimise_with_restarts

__all__ = ["Seeding", "TrialSetup", "Trial", "EpisodeResult", "pilco"]

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- seeding (the one place)
@dataclass(frozen=True)
class Seeding:
    """All randomness of a trial comes from ``(seed, stream)``.

    ``stream`` 0 is the experiment's own trial (every value of a sweep uses it, so that sweep values
    see the same start states); ``1 + j`` is fleet agent ``j``'s pre-training. Every generator is
    the trial's own (no global RNG), so trials that run side by side in one process draw exactly
    what they draw alone.
    """

    seed: int
    stream: int = 0

    def generators(self) -> tuple[np.random.Generator, torch.Generator]:
        """The numpy RNG of random actions and the torch RNG of the first policies' initialisation."""
        rng = np.random.default_rng([self.seed, self.stream])
        gen = torch.Generator().manual_seed(self.seed * 1_000 + self.stream)
        return rng, gen

    def restart_generator(self, episode: int, agent: int) -> torch.Generator:
        """The torch RNG of the fresh policies that the search of ``agent``'s policy at ``episode``
        draws (its own, so that the policies of one trial can search side by side)."""
        return torch.Generator().manual_seed(self._derive(episode, agent, 1))

    def _derive(self, *keys: int) -> int:
        return int(np.random.SeedSequence([self.seed, self.stream, *keys]).generate_state(1)[0])

    def reset_seed(self, episode: int, agent: int) -> int:
        """``env.reset(seed=...)`` of ``agent`` at ``episode`` (distinct for every combination)."""
        return self._derive(episode, agent)


# ---------------------------------------------------------------------------- the loop
@dataclass
class TrialSetup:
    """What a trial needs (built, and so validated, before any compute).

    Attributes:
        fleet: every agent's environment and task spec.
        learners: agents that act and learn; the others only contribute ``fixed_data``.
        policies: one ``shared`` policy (optimised through ``learners[0]``'s process) or one ``per_agent``.
        data: which samples each policy's model sees.
        model, policy: the ``model`` and ``policy`` config groups (``_target_`` nodes).
        optim: ``method``, ``iterations``, ``lr``, ``restarts``, ``plateau`` of the policy search.
        horizon: steps per episode and planning horizon.
        seeding: the trial's randomness.
        fixed_data: the non-learners' samples (fleet agents' own earlier runs), by agent.
        labels: columns every row carries (``experiment``, ``env``, ``seed``, ...).
        progress: policy-search progress bars (``None``: only on a terminal).
        top_k: ``data=top_k``: partners per learner (at most all the other agents).
        select_episodes: ``data=top_k``: the selection fit sees each agent's newest this many episodes.
        device: where the policy search's rollouts run (``None``: the CPU, with the models).
        arrivals: the episode at which each learner joins the fleet (default 0 for every one); a
            learner runs a random episode when it joins, and its policy from the next episode on.
            Until then it has no samples, and no model sees it. Needs ``per_agent`` policies.
        experience: learners that join with episodes of their own (``{agent: [Episode, ...]}``,
            e.g. their own earlier PILCO run): they run no random episode, and act with a policy
            from episode ``max(1, arrival)`` on.
        experience_policies: the policies (``state_dict``) such learners end their own runs with,
            by agent: their first search in the fleet starts there (a missing one: a fresh policy).
    """

    fleet: FleetEnv
    learners: list[int]
    policies: Policies
    data: DataSharing
    model: DictConfig
    policy: DictConfig
    optim: DictConfig
    horizon: int
    seeding: Seeding
    fixed_data: dict[int, list[Episode]] = field(default_factory=dict)
    labels: dict = field(default_factory=dict)
    progress: bool | None = None
    top_k: int = 2
    select_episodes: int = 1
    device: str | None = None
    arrivals: dict[int, int] = field(default_factory=dict)
    experience: dict[int, list[Episode]] = field(default_factory=dict)
    experience_policies: dict[int, dict | None] = field(default_factory=dict)

    def arrival(self, agent: int) -> int:
        """The episode at which learner ``agent`` joins."""
        return int(self.arrivals.get(agent, 0))

    def acts(self, agent: int, episode: int) -> str | None:
        """What learner ``agent`` does at ``episode``: ``"random"``, ``"policy"`` or ``None``."""
        start = self.arrival(agent)
        if agent in self.experience:
            return "policy" if episode >= max(1, start) else None
        return "random" if episode == start else ("policy" if episode > start else None)


@dataclass
class _Plan:
    agents: tuple[int, ...]  # the model's agents, in model order
    model: object
    corr: np.ndarray
    predicted: float
    fit_seconds: float
    policy_seconds: float
    chosen: int | None = None  # most_similar: the agent shared with
    chosen_corr: float | None = None
    terms: object = None  # the owner's predictive terms (computed before the searches run side by side)
    guard_gain: float | None = None  # guarded: the gain of sharing (nats per transition, or return)
    search: SearchReport = field(default_factory=SearchReport)  # what the policy search did


class Trial:
    """A fleet learning run; :meth:`step` runs the next episode and returns its rows."""

    def __init__(self, setup: TrialSetup):
        self.setup = setup
        self.rng, self.gen = setup.seeding.generators()
        self.data: dict[int, list[Episode]] = {a: list(setup.experience.get(a, [])) for a in setup.learners}
        self.next_episode = 0
        # the agent through whose process each policy is optimised
        self.owners = list(setup.learners) if setup.policies == Policies.per_agent else [setup.learners[0]]
        self.make_policy = instantiate(setup.policy, _partial_=True)
        self.policies = [self.make_policy(spec=setup.fleet.specs[a], generator=self.gen) for a in self.owners]
        for owner, policy in zip(self.owners, self.policies, strict=True):  # experienced: where they left off
            if setup.experience_policies.get(owner) is not None:
                policy.load_state_dict(setup.experience_policies[owner])
        self.model_record: dict = {}
        # every model's hyperparameters after its latest fit, by model name: its next fit starts there
        self.fit_states: dict[str, dict[str, torch.Tensor]] = {}
        self.fit_reports: list[dict] = []  # this episode's fits: name, role and FitReport
        self.search_reports: dict[int, SearchReport] = {}  # this episode's policy searches, by owner
        self.timings: dict[str, float] = {}  # this episode's wall seconds (step)

    # ------------------------------------------------------------------ state
    def snapshot(self) -> dict:
        return {
            "next_episode": self.next_episode,
            "data": {a: episodes_to_state(eps) for a, eps in self.data.items()},
            "policies": [module_state(p) for p in self.policies],
            "rng": rng_state(self.rng, self.gen),
            "models": self.model_record,
            "fit_states": {k: dict(v) for k, v in self.fit_states.items()},
        }

    def restore(self, state: dict) -> None:
        self.next_episode = int(state["next_episode"])
        self.data = {int(a): episodes_from_state(eps) for a, eps in state["data"].items()}
        for p, sd in zip(self.policies, state["policies"], strict=True):
            p.load_state_dict(sd)
        set_rng_state(state["rng"], self.rng, self.gen)
        self.model_record = state.get("models", {})
        self.fit_states = {k: dict(v) for k, v in state.get("fit_states", {}).items()}

    # ------------------------------------------------------------------ pieces
    def _samples(self, agent: int) -> list[Episode]:
        return self.data[agent] if agent in self.data else self.setup.fixed_data.get(agent, [])

    def _available(self) -> list[int]:
        return sorted(a for a in set(self.data) | set(self.setup.fixed_data) if self._samples(a))

    def _part(self, agent: int, part: str) -> tuple[torch.Tensor, torch.Tensor]:
        """``agent``'s transitions: ``all``, its ``newest`` episodes (``select_episodes``), or the
        ``train`` part of the guard's split (:func:`~fleet_rl.fleet.guard.holdout_split`)."""
        episodes, spec = self._samples(agent), self.setup.fleet.specs[agent]
        if part == "newest":
            return transitions(episodes[-self.setup.select_episodes :], spec)
        if part == "train":
            return holdout_split(episodes, spec)[0]
        return transitions(episodes, spec)

    def _fit(self, agents: tuple[int, ...], coupling: Coupling, cache: dict, matrices: list, role: str, part="all"):
        """The model over ``agents``' samples (``part`` of them, :meth:`_part`; fitted once per
        episode and choice); records its C."""
        key = (agents, coupling, part)
        if key not in cache:
            xs, ys, ts = [], [], []
            for idx, a in enumerate(agents):
                x, y = self._part(a, part)
                xs.append(x)
                ys.append(y)
                ts.append(torch.full((len(x),), idx, dtype=torch.long))
            suffix = "" if part == "all" else f":{part}"
            name = "|".join(map(str, agents)) + f":{coupling.value}{suffix}"
            t0 = time.perf_counter()
            model = instantiate(self.setup.model, _partial_=True)(num_agents=len(agents), coupling=coupling.value)
            model.fit(torch.cat(xs), torch.cat(ys), torch.cat(ts), warm_start=self.fit_states.get(name))
            seconds = time.perf_counter() - t0
            self.fit_states[name] = model.hyperparameter_state()
            self.fit_reports.append({"model": name, "role": role, "report": model.last_fit})
            corr = correlation_matrix(model)
            cache[key] = (model, corr, seconds)
            self.model_record[name] = {
                "lengthscales": model.lengthscales.detach().clone(),
                "signal_variances": model.signal_variances.detach().clone(),
                "noise_variances": model.noise_variances.detach().clone(),
                "correlation": torch.from_numpy(corr),
            }
            matrices.append(
                {
                    **{k: v for k, v in self.setup.labels.items() if k not in ("experiment", "env")},
                    "episode": self.next_episode,
                    "agents": list(agents),
                    "coupling": coupling.value,
                    "role": role,
                    "correlation": corr.tolist(),
                }
            )
        return cache[key]

    def _model_for(self, owner: int, cache: dict, matrices: list) -> _Plan:
        """The model that ``owner``'s policy is optimised through (fitted now, or from ``cache``)."""
        s = self.setup
        coupling = Coupling(s.model.coupling)
        agents = candidate_agents(s.data, owner, self._available())
        fit_seconds, chosen, chosen_corr, gain = 0.0, None, None, None
        if s.data == DataSharing.most_similar and len(agents) > 1:
            # a dependent GP over everyone finds the most correlated agent; then share with it only
            _, corr_all, dt = self._fit(agents, Coupling.dependent, cache, matrices, "select")
            fit_seconds += dt
            chosen, chosen_corr = most_similar(corr_all, agents, owner)
            agents = (owner, chosen)
        elif s.data == DataSharing.top_k and len(agents) > 1:
            # a dependent GP over everyone's newest episodes ranks the partners; share with the top k
            _, corr_all, dt = self._fit(agents, Coupling.dependent, cache, matrices, "select", "newest")
            fit_seconds += dt
            agents = tuple(sorted((owner, *top_partners(corr_all, agents, owner, s.top_k))))
        elif s.data == DataSharing.guarded and len(agents) > 1:
            gain, dt = self._guard_gain(owner, agents, coupling, cache, matrices)
            fit_seconds += dt
            if not guard_shares(gain):
                agents = (owner,)
        model, corr, dt = self._fit(agents, coupling, cache, matrices, "plan")
        fit_seconds += dt
        terms = model.predictive_terms(agents.index(owner))  # here: the model's caches fill in one thread
        plan = _Plan(agents, model, corr, float("nan"), fit_seconds, 0.0, chosen, chosen_corr, terms)
        plan.guard_gain = gain
        return plan

    def _guard_gain(self, owner: int, agents: tuple[int, ...], coupling: Coupling, cache: dict, matrices: list):
        """``(g_owner, fit seconds)``: how much better the shared model predicts ``owner``'s held-out
        samples than its own model (:mod:`fleet_rl.fleet.guard`)."""
        shared, _, dt_shared = self._fit(agents, coupling, cache, matrices, "guard", "train")
        alone, _, dt_alone = self._fit((owner,), coupling, cache, matrices, "guard", "train")
        x, y = holdout_split(self._samples(owner), self.setup.fleet.specs[owner])[1]
        gain = heldout_log_likelihood(shared, agents.index(owner), x, y) - heldout_log_likelihood(alone, 0, x, y)
        return gain, dt_shared + dt_alone

    def _alone_plan(self, owner: int, cache: dict, matrices: list) -> _Plan:
        """``owner``'s own model (``C = I``: the ``independent`` strategy's), for the return guard."""
        model, corr, dt = self._fit((owner,), Coupling.independent, cache, matrices, "guard")
        return _Plan((owner,), model, corr, float("nan"), dt, 0.0, terms=model.predictive_terms(0))

    def _own_return(self, owner: int, policy, alone: _Plan) -> float:
        """The expected return of ``policy`` under ``owner``'s own model (``-inf`` where its rollout
        is not a valid Gaussian there)."""
        s = self.setup
        spec = s.fleet.specs[owner]
        request = Request(
            policy, alone.terms, spec, s.horizon, grad=False, compile=bool(s.optim.compile), device=s.device
        )
        try:
            return float(evaluate_returns(request)[0])
        except MomentMatchingError:
            return -math.inf

    def _guard_by_return(self, owner: int, policy, shared: _Plan, alone_policy, alone: _Plan) -> _Plan:
        """Keep the policy searched through the shared model only if the learner's own model expects
        more of it than of the policy searched through the own model (ties go to alone); the other
        policy is dropped. The gain is the difference of the two expected returns."""
        gain = self._own_return(owner, policy, alone) - alone.predicted
        chosen = shared if guard_shares(gain) else alone
        if chosen is alone:
            policy.load_state_dict(alone_policy.state_dict())
        chosen.guard_gain = gain
        chosen.fit_seconds = shared.fit_seconds + alone.fit_seconds
        chosen.policy_seconds = shared.policy_seconds + alone.policy_seconds
        return chosen

    def _searches(self, models: list[_Plan | None], cache: dict, matrices: list) -> list[_Plan | None]:
        """Every acting policy's search (``None``: a policy not used this episode), side by side;
        the return guard adds each sharing learner's search through its own model, from a copy of
        the same policy, and then picks one of the two."""
        s = self.setup
        active = [i for i, m in enumerate(models) if m is not None]  # the owners acting with a policy
        jobs = [(self.owners[i], self.policies[i], models[i]) for i in active]
        guarded = s.data == DataSharing.guarded_returns
        pairs = [i for i in active if guarded and len(models[i].agents) > 1]
        alone = {i: self._alone_plan(self.owners[i], cache, matrices) for i in pairs}
        copies = {i: copy.deepcopy(self.policies[i]) for i in pairs}
        jobs += [(self.owners[i], copies[i], alone[i]) for i in pairs]
        searched = lockstep_map(lambda job: self._search(*job), jobs)  # the searches side by side
        plans: list[_Plan | None] = list(models)
        for i, plan in zip(active, searched[: len(active)], strict=True):
            plans[i] = plan

        def choose(i: int) -> _Plan:  # alone[i] was searched in place
            return self._guard_by_return(self.owners[i], self.policies[i], plans[i], copies[i], alone[i])

        for i, plan in zip(pairs, lockstep_map(choose, pairs), strict=True):  # own-model rollouts side by side
            plans[i] = plan
        return plans

    def _search(self, owner: int, policy, plan: _Plan) -> _Plan:
        """Optimise ``owner``'s ``policy`` through ``plan``'s model; the plan with its predicted return."""
        s = self.setup
        t0 = time.perf_counter()
        spec = s.fleet.specs[owner]
        restarts = s.seeding.restart_generator(self.next_episode, owner)
        plan.predicted = optimise_with_restarts(
            policy,
            plan.terms,
            spec,
            s.horizon,
            lambda: self.make_policy(spec=spec, generator=restarts),
            s.optim.restarts,
            s.optim.plateau,
            report=plan.search,
            iterations=s.optim.iterations,
            method=str(getattr(s.optim.method, "value", s.optim.method)),
            lr=s.optim.lr,
            progress=s.progress,
            unit_steps=bool(s.optim.unit_steps),
            compile=bool(s.optim.compile),
            device=s.device,
        )
        plan.policy_seconds = time.perf_counter() - t0
        return plan

    def _policy_index(self, agent: int) -> int:
        return self.owners.index(agent) if len(self.owners) > 1 else 0

    def _row(self, agent: int, k: int, ep: Episode, plan: _Plan | None) -> dict:
        row = {**self.setup.labels, "agent": agent, "episode": k, "return": ep.ret}
        row.update(predicted_return=None, n_train=0, shared_with=None, correlation=None)
        row.update(fit_seconds=0.0, policy_seconds=0.0)
        if self.setup.arrivals or self.setup.experience:
            row.update(arrived=self.setup.arrival(agent), experienced=agent in self.setup.experience)
        if self.setup.data in (DataSharing.guarded, DataSharing.guarded_returns):
            row["guard_gain"] = None if plan is None else plan.guard_gain
        if plan is None:
            return row
        others = [a for a in plan.agents if a != agent]
        if plan.chosen is not None:
            shared, corr = str(plan.chosen), plan.chosen_corr
        else:
            shared = "|".join(map(str, others)) or None
            corr = None
            if len(others) == 1 and agent in plan.agents:
                corr = float(plan.corr[plan.agents.index(agent), plan.agents.index(others[0])])
        row.update(
            predicted_return=float(plan.predicted),
            n_train=int(plan.model.train_inputs.shape[0]),
            shared_with=shared,
            correlation=corr,
            fit_seconds=plan.fit_seconds,
            policy_seconds=plan.policy_seconds,
        )
        return row

    # ------------------------------------------------------------------ one episode
    def fit(self) -> tuple[list[_Plan], dict, list[dict]]:
        """Fit episode ``next_episode``'s models (every policy's, as :meth:`step` does first),
        without searching or acting; ``(plans, fitted models by choice, correlation matrices)``.
        Each model's hyperparameters go to :attr:`fit_states`, what it did to :attr:`fit_reports`."""
        cache: dict = {}
        matrices: list[dict] = []
        self.model_record = {}  # this episode's models
        self.fit_reports = []
        k = self.next_episode
        plans = [
            self._model_for(o, cache, matrices) if self.setup.acts(o, k) == "policy" else None for o in self.owners
        ]
        return plans, cache, matrices  # in order

    def step(self) -> tuple[list[dict], list[dict]]:
        """Run episode ``next_episode`` for every learner; return its ``(rows, correlation matrices)``.

        :attr:`timings` then holds the episode's wall seconds (``fits``, ``searches``, ``episode``),
        :attr:`search_reports` the :class:`~fleet_rl.pilco.search.SearchReport` of every policy
        searched, by the agent that owns it.
        """
        s, k = self.setup, self.next_episode
        plans: list[_Plan | None] = [None] * len(self.policies)
        matrices: list[dict] = []
        t0 = time.perf_counter()
        self.search_reports = {}
        if any(s.acts(o, k) == "policy" for o in self.owners):
            models, cache, matrices = self.fit()
            t1 = time.perf_counter()
            plans = self._searches(models, cache, matrices)
            self.search_reports = {o: p.search for o, p in zip(self.owners, plans, strict=True) if p is not None}
        else:
            t1 = t0
        t2 = time.perf_counter()
        rows = []
        for a in s.learners:
            act = s.acts(a, k)
            if act is None:
                continue
            i = self._policy_index(a)
            policy = None if act == "random" else self.policies[i]
            env, spec = s.fleet.envs[a], s.fleet.specs[a]
            ep = run_episode(env, spec, s.horizon, policy, self.rng, s.seeding.reset_seed(k, a))
            self.data[a].append(ep)
            rows.append(self._row(a, k, ep, None if act == "random" else plans[i]))
        self.next_episode = k + 1
        self.timings = {"fits": t1 - t0, "searches": t2 - t1, "episode": time.perf_counter() - t0}
        return rows, matrices

    def samples(self) -> dict[int, list[Episode]]:
        """The learners' episodes so far."""
        return {a: list(eps) for a, eps in self.data.items()}


# ---------------------------------------------------------------------------- one agent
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

    A thin wrapper over the PILCO loop (:class:`Trial`, a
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
    name = getattr(getattr(env, "spec", None), "id", None) or type(env).__name__
    model = {"_target_": "fleet_rl.models.DependentGP", **(model_kwargs or {}), "coupling": "pooled"}
    policy = {
        "_target_": "fleet_rl.pilco.make_policy",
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
