"""The experiment runner: validate everything, then run the trials with a checkpoint per episode.

:func:`build_plan` turns a composed config into the trials to run, building every environment
(so that a negative mass or an unknown parameter fails) and checking every value before any
compute. :func:`run_experiment` then

* loads the run directory's checkpoint (a finished run is skipped; an unfinished one continues
  from its last finished episode, with the same data, policies and RNG states, so that its
  ``episodes.csv`` equals an uninterrupted run's);
* obtains the fleet agents' samples (cart-pole: cached pre-training, :mod:`fleet_rl.fleet.pretrain`);
* runs each trial (one, or one per value of a sweep) episode by episode, checkpointing and
  rewriting the result files atomically after each.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from fleet_rl._checks import integer, positive, rollout_device
from fleet_rl._files import file_lock
from fleet_rl.errors import ConfigError, RunDirectoryError
from fleet_rl.experiments.checkpoint import CHECKPOINT, config_hash
from fleet_rl.experiments.config import EXPERIMENTS, Config
from fleet_rl.experiments.provenance import code_version, machine
from fleet_rl.experiments.results import EPISODES_CSV, MEMBERS_CSV, write_csv, write_results
from fleet_rl.fleet.agents import FleetEnv
from fleet_rl.fleet.loop import Seeding, Trial, TrialSetup
from fleet_rl.fleet.pretrain import fleet_samples
from fleet_rl.fleet.sharing import Arrival, DataSharing, Policies
from fleet_rl.fleet.state import FORMAT, OWN_DIRECTORY, load_state, read_checkpoint, save_state
from fleet_rl.memory import keep_freed_memory
from fleet_rl.pilco.lockstep import lockstep_map
from fleet_rl.pilco.rollout import check_compiler

__all__ = ["ExperimentPlan", "build_plan", "fleet_members", "run_experiment", "trial_setup"]

log = logging.getLogger(__name__)


@dataclass
class ExperimentPlan:
    """A validated experiment: its trials' fleets, who needs pre-training, and the checked values
    that its trials are built from. :func:`build_plan` makes it, and is where a configuration is
    checked; the run path (:func:`trial_setup`, :func:`run_experiment`) trusts it.

    Every seed of a lockstep run (``trials``) has environments of its own, since its trial steps them
    while the others step theirs.
    """

    cfg: DictConfig
    name: str
    base: FleetEnv  # the fleet as configured (the first seed's fleet agents' pre-training uses it)
    fleets: list[FleetEnv]  # the first seed's, one per sweep value
    sweep_values: list[float | None]
    fleet_agents: list[int]  # agents whose samples come from pre-training
    learners: list[int]
    cache_dir: Path | None
    policies: Policies
    data: DataSharing
    device: torch.device | None  # where the policy searches' rollouts run (None: the CPU)
    arrivals: dict[int, int]  # the episode at which each learner joins (empty: all at 0)
    experienced: list[int]  # learners that join with their own earlier episodes (arrival=newcomers)
    bases: dict[int, FleetEnv] = dataclasses.field(default_factory=dict)  # base fleet by seed
    trial_fleets: dict[tuple[int, int], FleetEnv] = dataclasses.field(default_factory=dict)  # by (seed, sweep index)

    @property
    def sweep(self) -> bool:
        return self.sweep_values != [None]

    def close(self) -> None:
        every = [self.base, *self.fleets, *self.bases.values(), *self.trial_fleets.values()]
        for f in {id(f): f for f in every}.values():
            f.close()


def _need_int(value, name: str, minimum: int) -> int:
    return _as_config_error(integer, value, name, minimum=minimum)


def _need_positive(value, name: str) -> float:
    return _as_config_error(positive, value, name)


def _as_config_error(check, *args, **kwargs):
    """``check(*args, **kwargs)`` (a :mod:`fleet_rl._checks` function), its ValueError a ConfigError."""
    try:
        return check(*args, **kwargs)
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _make_fleet(cfg: DictConfig, agents: list[dict], steps: int) -> FleetEnv:
    return instantiate(cfg.env, _partial_=True, _convert_="all")(agents=agents, max_episode_steps=steps)


def _check_keys(cfg: DictConfig, schema=Config, prefix: str = "") -> None:
    """Keys added with ``+key=...`` that the schema does not know are errors too (misspelt keys)."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key in cfg.keys():
        if key not in fields:
            raise ConfigError(f"unknown config key '{prefix}{key}' (not in {schema.__name__})")
        sub = fields[key].default_factory if fields[key].default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(sub):
            _check_keys(cfg[key], sub, f"{prefix}{key}.")


def _configured_agents(cfg: DictConfig) -> list[dict]:
    return [dict(a) for a in OmegaConf.to_container(cfg.env, resolve=True)["agents"]]


def fleet_members(cfg: DictConfig) -> list[dict]:
    """The agents' keyword arguments of a fleet built from ``cfg.fleet``
    (:class:`~fleet_rl.experiments.config.FleetConfig`).

    Raises:
        ConfigError: one line, for a ``size`` below 1 or a spread that is not two finite numbers.
    """
    f = cfg.fleet
    size = _need_int(f.size, "fleet.size", 1)
    spread = [float(v) for v in f.spread]
    if len(spread) != 2 or not all(math.isfinite(v) for v in spread):
        raise ConfigError(f"fleet.spread must be two finite numbers [low, high], got {list(f.spread)}")
    base = dict(OmegaConf.to_container(f.base, resolve=True))
    dissimilar = None if f.dissimilar is None else dict(OmegaConf.to_container(f.dissimilar, resolve=True))
    spread_members = size - (dissimilar is not None)
    values = np.linspace(spread[0], spread[1], spread_members) if spread_members > 1 else np.array(spread[:1])
    members = [{**base, f.spread_param: float(round(v, 12))} for v in values[:spread_members]]
    if dissimilar is not None:
        members.append({**base, **dissimilar})
    return members


def _arrivals(cfg: DictConfig, n: int, learners: list[int]) -> tuple[dict[int, int], list[int]]:
    """``(arrivals, experienced)`` of ``cfg.fleet.arrival`` for a fleet of ``n`` members (see
    :class:`~fleet_rl.experiments.config.FleetConfig`); a one-line ConfigError for bad values."""
    f = cfg.fleet
    arrival = Arrival(f.arrival)
    if arrival == Arrival.together:
        return {}, []
    if f.size is None or cfg.experiment.policies != Policies.per_agent or sorted(learners) != list(range(n)):
        raise ConfigError(
            f"fleet.arrival={arrival.value} needs a fleet experiment (+experiment=fleet: fleet.size set, "
            "every member a learner with its own policy)"
        )
    if arrival == Arrival.newcomers:
        newcomers = _need_int(f.newcomers, "fleet.newcomers", 1)
        if newcomers >= n:
            raise ConfigError(
                f"fleet.newcomers must be below fleet.size ({n}) to leave experienced members, got {newcomers}"
            )
        _need_int(f.experience, "fleet.experience", 0)
        return {}, list(range(newcomers, n))
    stagger = _need_int(f.stagger, "fleet.stagger", 1)
    if (n - 1) * stagger >= int(cfg.episodes):
        raise ConfigError(
            f"fleet.arrival=staggered: the last member joins at episode {(n - 1) * stagger} "
            f"(fleet.stagger={stagger}, fleet.size={n}), so episodes must be above it, got {cfg.episodes}"
        )
    return {a: a * stagger for a in range(n)}, []


def build_plan(cfg: DictConfig) -> ExperimentPlan:
    """Check ``cfg`` and build its environments; raise a one-line :class:`~fleet_rl.errors.ConfigError`
    naming any problem."""
    _check_keys(cfg)
    exp = cfg.experiment
    if exp.name == "none":
        raise ConfigError(f"no experiment chosen: add +experiment=NAME, NAME one of {', '.join(EXPERIMENTS)}")
    _need_int(cfg.seed, "seed", 0)
    _need_int(cfg.trials, "trials", 1)
    _need_int(cfg.episodes, "episodes", 0)
    _need_int(cfg.horizon, "horizon", 1)
    _need_int(cfg.optim.iterations, "optim.iterations", 0)
    _need_int(cfg.optim.restarts, "optim.restarts", 0)
    _need_int(cfg.policy.num_basis, "policy.num_basis", 1)
    _need_int(cfg.model.fit_iterations, "model.fit_iterations", 0)
    _need_int(cfg.threads, "threads", 0)
    if cfg.stop_after_episode is not None:
        _need_int(cfg.stop_after_episode, "stop_after_episode", 0)
    _need_positive(cfg.optim.lr, "optim.lr")
    _need_positive(cfg.policy.trig_lengthscale, "policy.trig_lengthscale")
    if cfg.optim.compile:
        check_compiler()
    try:
        device = rollout_device(cfg.device)
    except ValueError as err:
        raise ConfigError(str(err)) from None

    agents = fleet_members(cfg) if cfg.fleet.size is not None else _configured_agents(cfg)
    n = len(agents)
    if n == 0:
        raise ConfigError("env.agents must list at least one agent")
    learners = list(range(n)) if exp.learners is None else list(exp.learners)
    if not learners or len(set(learners)) != len(learners) or not all(0 <= a < n for a in learners):
        raise ConfigError(f"experiment.learners must be distinct agent indices in [0, {n}), got {learners}")
    if exp.data in (DataSharing.most_similar, DataSharing.top_k) and n < 2:
        raise ConfigError(f"experiment.data={exp.data.value} needs at least two agents in env.agents")
    if exp.data == DataSharing.top_k:
        _need_int(cfg.fleet.top_k, "fleet.top_k", 1)
        _need_int(cfg.fleet.select_episodes, "fleet.select_episodes", 1)
    fleet_agents = [] if exp.data == DataSharing.own else [a for a in range(n) if a not in learners]
    arrivals, experienced = _arrivals(cfg, n, learners)
    if fleet_agents or experienced:
        _need_int(cfg.pretrain.episodes, "pretrain.episodes", 0)
        _need_int(cfg.pretrain.horizon, "pretrain.horizon", 1)
        _need_int(cfg.pretrain.iterations, "pretrain.iterations", 0)
    steps = max(cfg.horizon, cfg.pretrain.horizon if fleet_agents or experienced else 1)

    values: list[float | None] = [None]
    if exp.sweep_agent is not None:
        if not 0 <= exp.sweep_agent < n or exp.sweep_agent not in learners:
            raise ConfigError(f"experiment.sweep_agent must be one of the learners {learners}, got {exp.sweep_agent}")
        if not cfg.mass_grid:
            raise ConfigError("mass_grid must list at least one value for a sweep (experiment.sweep_agent is set)")
        values = list(cfg.mass_grid)

    # a model of every size the run fits: the constructor checks its settings (no compute)
    model_cfg = cfg.model
    try:
        instantiate(model_cfg, _partial_=True)(num_agents=n)
    except ValueError as err:
        raise ConfigError(f"model.{err}") from None

    def fleets_of_a_seed() -> tuple[FleetEnv, list[FleetEnv]]:
        base = _make_fleet(cfg, agents, steps)
        fleets = []
        for v in values:
            trial_agents = copy.deepcopy(agents)
            if v is not None:
                trial_agents[exp.sweep_agent][exp.sweep_param] = v
            try:
                fleets.append(_make_fleet(cfg, trial_agents, steps) if v is not None else base)
            except ValueError as err:
                base.close()
                raise ConfigError(f"mass_grid value {v}: {err}") from None
        return base, fleets

    cache_dir = Path(cfg.cache_dir) if fleet_agents or experienced else None
    base, fleets = fleets_of_a_seed()
    shared = Policies(exp.policies), DataSharing(exp.data), device, arrivals, experienced
    plan = ExperimentPlan(cfg, exp.name, base, fleets, values, fleet_agents, learners, cache_dir, *shared)
    for i in range(int(cfg.trials)):
        seed = int(cfg.seed) + i
        plan.bases[seed], seed_fleets = (base, fleets) if i == 0 else fleets_of_a_seed()
        plan.trial_fleets.update({(seed, t): f for t, f in enumerate(seed_fleets)})
    return plan


def _trial_ids(plan: ExperimentPlan) -> list[tuple[int, int]]:
    """``(seed, sweep index)`` of every trial of the run, seed-major: ``seed ... seed + trials - 1``."""
    first = int(plan.cfg.seed)
    return [(first + i, t) for i in range(int(plan.cfg.trials)) for t in range(len(plan.fleets))]


def _new_state(h: str, trials: int) -> dict:
    slots = [
        {"rows": [], "correlation_rows": [], "matrices": [], "state": None, "samples": None} for _ in range(trials)
    ]
    return {"format": FORMAT, "config_hash": h, "finished": False, "trials": slots, "code_versions": [], "machines": []}


def _flatten(state: dict) -> None:
    """The run's rows, correlation rows, matrices and samples, trial after trial (``trials`` order):
    what the result files hold, whichever trials ran side by side."""
    for key in ("rows", "correlation_rows", "matrices"):
        state[key] = [r for t in state["trials"] for r in t[key]]
    state["samples"] = [t["samples"] for t in state["trials"] if t["samples"] is not None]


def trial_setup(
    plan: ExperimentPlan,
    t: int,
    fixed: dict,
    seed: int | None = None,
    experience: dict | None = None,
    experience_policies: dict | None = None,
) -> TrialSetup:
    """The :class:`~fleet_rl.fleet.loop.TrialSetup` of ``plan``'s sweep value ``t`` for ``seed``
    (default ``cfg.seed``); ``fixed``: the fleet agents' samples; ``experience`` and
    ``experience_policies``: the experienced members' own earlier episodes and the policies they
    ended with (``arrival=newcomers``)."""
    cfg = plan.cfg
    seed = int(cfg.seed) if seed is None else int(seed)
    labels = {"experiment": plan.name, "env": plan.base.name, "seed": seed}
    if plan.sweep:
        labels["mass_b"] = float(plan.sweep_values[t])
    if cfg.fleet.size is not None:
        labels["strategy"] = str(cfg.fleet.strategy)
    return TrialSetup(
        fleet=plan.trial_fleets[(seed, t)],
        learners=plan.learners,
        policies=plan.policies,
        data=plan.data,
        model=cfg.model,
        policy=cfg.policy,
        optim=cfg.optim,
        horizon=int(cfg.horizon),
        seeding=Seeding(seed, 0),
        fixed_data=fixed,
        labels=labels,
        progress=cfg.progress,
        top_k=int(cfg.fleet.top_k),
        select_episodes=int(cfg.fleet.select_episodes),
        device=plan.device,
        arrivals=plan.arrivals,
        experience=experience or {},
        experience_policies=experience_policies or {},
    )


def _summary(rows: list[dict]) -> str:
    parts = []
    for r in rows:
        pred = "" if r["predicted_return"] is None else f" (predicted {r['predicted_return']:.2f})"
        share = "" if r["shared_with"] is None else f" shared with {r['shared_with']}"
        parts.append(f"agent {r['agent']} return {r['return']:.2f}{pred}{share}")
    r0 = rows[0]
    return f"{', '.join(parts)}; n={r0['n_train']}, fit {r0['fit_seconds']:.1f} s, policy {r0['policy_seconds']:.1f} s"


def _override(group: str, key: str, value: bool | float) -> str:
    """``group.key=value`` as a command-line override that gives ``value`` back exactly."""
    if isinstance(value, bool):
        text = str(value).lower()
    else:
        text = str(int(value)) if float(value).is_integer() else repr(float(value))
    return f"{group}.{key}={text}"


def _started_with(cfg: DictConfig, ckpt: Path) -> str | None:
    """The override (``"optim.compile=..."``) under which the run in ``ckpt`` was started, if it
    differs from ``cfg`` only in the kind of rollout steps; else ``None``."""
    other = cfg.copy()
    other.optim.compile = not cfg.optim.compile
    if config_hash(other) == read_checkpoint(ckpt).get("config_hash"):
        return _override("optim", "compile", bool(other.optim.compile))
    return None


def run_experiment(cfg: DictConfig, out_dir: str | Path, before_compute: Callable[[], None] | None = None) -> Path:
    """Run (or continue, or skip if finished) the experiment ``cfg`` in ``out_dir``; return ``episodes.csv``.

    The run holds ``out_dir/run.lock`` throughout, so a second process given the same directory
    (two sweep jobs whose overrides differ only in a key left out of the directory's name) stops
    with a one-line error instead of writing over the first one's checkpoint.

    Args:
        before_compute: called once the configuration and the directory's checkpoint have passed
            every check, before the run writes or computes anything (not for a finished run); the
            command line writes its record of the command there.
    """
    out_dir = Path(out_dir)
    plan = build_plan(cfg)  # everything is checked before any compute
    try:
        with file_lock(out_dir / "run", wait=False) as taken:
            if not taken:
                raise RunDirectoryError(f"{out_dir} is being run by another process: {OWN_DIRECTORY}")
            return _run_locked(cfg, out_dir, plan, before_compute)
    finally:
        plan.close()  # on every path: finished, stopped, refused or failed


def _seed_cfg(cfg: DictConfig, seed: int) -> DictConfig:
    out = copy.deepcopy(cfg)
    out.seed = seed
    return out


def _fleet_samples(
    plan: ExperimentPlan, seeds: list[int], agents: list[int], episodes=None, policies: dict | None = None
) -> dict[int, dict]:
    """``agents``' own PILCO samples for every seed (pre-trained side by side where not cached):
    the fleet agents', or with ``episodes`` set (``pretrain.episodes`` replaced), the experienced
    members'. ``policies``: filled with each seed's ``{agent: policy state_dict}`` they ended with."""
    if policies is not None:
        policies.update({s: {} for s in seeds})
    if not agents:
        return {s: {} for s in seeds}

    def cfg_of(seed: int) -> DictConfig:
        c = _seed_cfg(plan.cfg, seed)
        if episodes is not None:
            c.pretrain.episodes = int(episodes)
        return c

    def samples(seed: int) -> dict:
        into = None if policies is None else policies[seed]
        return fleet_samples(cfg_of(seed), plan.bases[seed], agents, plan.cache_dir, into)

    got = lockstep_map(samples, seeds)
    return dict(zip(seeds, got, strict=True))


def _record(plan: ExperimentPlan, slot: dict, trial: Trial, t: int, k: int, rows: list, matrices: list) -> None:
    """Add episode ``k``'s rows of ``trial`` (sweep value ``t``) to its part ``slot`` of the state."""
    cfg = plan.cfg
    slot["rows"] += rows
    slot["matrices"] += matrices
    seed = trial.setup.seeding.seed
    if plan.sweep and k > 0:
        a, b = plan.learners[0], cfg.experiment.sweep_agent
        r = next(r for r in rows if r["agent"] == a)
        slot["correlation_rows"].append(
            {
                "seed": seed,
                "episode": k,
                "agent_a": a,
                "agent_b": b,
                "mass_b": float(plan.sweep_values[t]),
                "correlation": r["correlation"],
            }
        )
    slot["state"] = trial.snapshot()
    if trial.next_episode > cfg.episodes:  # keep the finished trial's samples (load_samples)
        mass = None if plan.sweep_values[t] is None else float(plan.sweep_values[t])
        slot["samples"] = {"trial": t, "seed": seed, "mass_b": mass, "episodes": slot["state"]["data"]}
        slot["state"] = None


def _run_locked(cfg: DictConfig, out_dir: Path, plan: ExperimentPlan, before_compute=None) -> Path:
    h = config_hash(cfg)
    ckpt = out_dir / CHECKPOINT
    ids = _trial_ids(plan)
    try:
        state = load_state(ckpt, h) or _new_state(h, len(ids))
    except RunDirectoryError:
        started = _started_with(cfg, ckpt)
        if started:
            message = f"{ckpt} holds this run with {started}: pass {started} to continue it, or {OWN_DIRECTORY}"
            raise RunDirectoryError(message) from None
        raise
    csv_path = out_dir / EPISODES_CSV
    if before_compute is not None and not state["finished"]:
        before_compute()
    if cfg.fleet.size is not None:  # who the members are: agent index and environment parameters
        spread = str(cfg.fleet.spread_param)
        members = [
            {"agent": i, spread: getattr(env.unwrapped, spread, None), **p}
            for i, (p, env) in enumerate(zip(plan.base.params, plan.base.envs, strict=True))
        ]
        write_csv(out_dir / MEMBERS_CSV, members, list({k: None for m in members for k in m}))
    _flatten(state)
    if state["finished"]:
        write_results(out_dir, state, plan.sweep)
        log.info("%s %s: already finished; results in %s", plan.name, _seeds_text(cfg), csv_path)
        return csv_path
    version = code_version()
    versions = state["code_versions"]
    if not versions or versions[-1] != version:  # the code this process runs the rest of the run with
        versions.append(version)
    machines = state.setdefault("machines", [])
    if not machines or machines[-1] != machine():  # and the machine, whose rounding it gets
        machines.append(machine())
    keep_freed_memory()  # glibc: reuse freed [n, n] blocks instead of faulting pages in again
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if state["rows"]:
        log.info("%s %s: resuming after %d finished rows (%s)", plan.name, _seeds_text(cfg), len(state["rows"]), ckpt)
    log.info("%s %s: code %s, config %s, on %s", plan.name, _seeds_text(cfg), version, h[:12], machine())

    seeds = sorted({seed for seed, _ in ids})
    fixed = _fleet_samples(plan, seeds, plan.fleet_agents)
    policies: dict[int, dict] = {}
    experience = _fleet_samples(plan, seeds, plan.experienced, cfg.fleet.experience, policies)
    trials = []
    for (seed, t), slot in zip(ids, state["trials"], strict=True):
        trial = None
        if slot["samples"] is None:  # not finished
            trial = Trial(trial_setup(plan, t, fixed[seed], seed, experience[seed], policies[seed]))
            if slot["state"] is not None:
                trial.restore(slot["state"])
        trials.append(trial)

    per_trial = cfg.episodes + 1
    done = sum(per_trial if tr is None else tr.next_episode for tr in trials)
    show = sys.stderr.isatty() if cfg.progress is None else bool(cfg.progress)
    bar = tqdm(total=len(ids) * per_trial, initial=done, desc=plan.name, unit="episode", disable=not show)
    try:
        while True:
            active = [i for i, tr in enumerate(trials) if tr is not None and tr.next_episode <= cfg.episodes]
            if not active:
                break
            k = min(trials[i].next_episode for i in active)
            active = [i for i in active if trials[i].next_episode == k]  # lockstep: one episode for all
            outputs = lockstep_map(lambda i: trials[i].step(), active)
            for i, (rows, matrices) in zip(active, outputs, strict=True):
                _record(plan, state["trials"][i], trials[i], ids[i][1], k, rows, matrices)
            state["finished"] = all(slot["samples"] is not None for slot in state["trials"])
            _flatten(state)
            save_state(ckpt, state)
            write_results(out_dir, state, plan.sweep)
            bar.update(len(active))
            for i, (rows, _) in zip(active, outputs, strict=True):
                seed, t = ids[i]
                sweep = f" mass_b={plan.sweep_values[t]}" if plan.sweep else ""
                log.info("%s seed=%d%s episode %d/%d: %s", plan.name, seed, sweep, k, cfg.episodes, _summary(rows))
            if cfg.stop_after_episode is not None and k == cfg.stop_after_episode and not state["finished"]:
                log.info("stopping after episode %d as asked (stop_after_episode); rerun to continue", k)
                return csv_path
    finally:
        bar.close()
    log.info("%s %s finished: %s", plan.name, _seeds_text(cfg), csv_path)
    return csv_path


def _seeds_text(cfg: DictConfig) -> str:
    first, k = int(cfg.seed), int(cfg.trials)
    return f"seed={first}" if k == 1 else f"seeds {first}-{first + k - 1}"
