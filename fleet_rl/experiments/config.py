"""Structured-config schemas of the experiments, registered in Hydra's ConfigStore.

``conf/config.yaml`` starts its defaults list with ``fleet_rl_schema`` (:class:`Config`), so every
group file and command-line override is merged into these dataclasses: a misspelt key or a value of
the wrong type fails while Hydra composes the config, before any compute. :func:`validate` checks
the values (ranges, agent indices, env parameters) the schema cannot express, also before compute.

An experiment (``docs/design.md``, "Experiments") is a configuration of one loop:

* ``env.agents``: every agent's environment parameters (agent 0 is the target);
* ``experiment.learners``: the agents that act and learn in this run; the others are fleet agents
  whose samples come from their own earlier (pre-trained, cached) PILCO runs;
* ``experiment.data``: which samples a learner's model sees: ``all`` agents', its ``own``, or its own
  plus the ``most_similar`` agent's (highest learned correlation, chosen at each episode);
* ``model.coupling``: how the model couples the agents it sees (pooled, dependent, independent);
* ``experiment.policies``: ``shared`` (one policy, optimised through the first learner's process,
  that every learner runs) or ``per_agent`` (each optimised through its own agent's process);
* ``experiment.sweep_agent`` / ``sweep_param`` with ``mass_grid``: repeat the run for each value;
* ``fleet``: ``+experiment=fleet`` builds ``env.agents`` from ``fleet.size`` members whose
  parameters spread evenly (:class:`FleetConfig`), all of them learners, and the ``strategy`` group
  sets ``experiment.data`` and ``model.coupling`` (``independent``, ``pooled``, ``dependent``,
  ``top_k``, ``guarded``, ``guarded_returns``).
"""

import inspect
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import II

from fleet_rl import conf
from fleet_rl.envs.fleet import EnvName
from fleet_rl.fleet.sharing import Arrival, DataSharing, Policies
from fleet_rl.models.dependent_gp import Coupling, DependentGP
from fleet_rl.pilco.episodes import make_policy
from fleet_rl.pilco.policy import PolicyForm, Squash
from fleet_rl.pilco.search import Method, optimise_policy, optimise_with_restarts

__all__ = [
    "Config",
    "EnvConfig",
    "ModelConfig",
    "PolicyConfig",
    "OptimConfig",
    "ExperimentConfig",
    "PretrainConfig",
    "FleetConfig",
    "EnvName",
    "Coupling",
    "Method",
    "Policies",
    "DataSharing",
    "EXPERIMENTS",
    "register_configs",
]

# the experiments are the files of the ``experiment`` config group, by name
EXPERIMENTS: tuple[str, ...] = tuple(conf.group("experiment"))


@dataclass
class EnvConfig:
    """The fleet: ``agents[i]`` are agent ``i``'s keyword arguments, ``common`` everyone's."""

    _target_: str = "fleet_rl.fleet.agents.make_fleet_env"
    name: EnvName = EnvName.pendulum
    agents: list[dict[str, Any]] = field(default_factory=lambda: [{}])
    common: dict[str, Any] = field(default_factory=dict)


_GP = inspect.signature(DependentGP).parameters
_POLICY = inspect.signature(make_policy).parameters
_SEARCH = inspect.signature(optimise_policy).parameters
_RESTARTS = inspect.signature(optimise_with_restarts).parameters


@dataclass
class ModelConfig:
    """Keyword arguments of :class:`fleet_rl.models.DependentGP` (``num_agents`` is set per fit);
    every default is ``DependentGP``'s own (see its docstring for what each one does)."""

    _target_: str = "fleet_rl.models.DependentGP"
    coupling: Coupling = Coupling(_GP["coupling"].default)
    shared_correlation: bool = _GP["shared_correlation"].default
    noise_floor: float = _GP["noise_floor"].default
    max_jitter_tries: int = _GP["max_jitter_tries"].default
    fit_iterations: int = _GP["fit_iterations"].default  # L-BFGS iterations of a fit from the data
    # a refit from the model's previous episode's hyperparameters (PILCO's warm start; null: every fit from the data)
    refit_iterations: int | None = _GP["refit_iterations"].default
    refit_tolerance: float = _GP["refit_tolerance"].default  # a refit stops once an iteration changes the loss by less
    snr_max: float = _GP["snr_max"].default
    lengthscale_max: float = _GP["lengthscale_max"].default
    sparse_threshold: int | None = _GP["sparse_threshold"].default  # FITC above this many samples (null: never)
    num_inducing: int = _GP["num_inducing"].default
    inducing_seed: int = _GP["inducing_seed"].default
    inducing_jitter: float = _GP["inducing_jitter"].default  # ridge on K_mm relative to the signal variance
    fit_subset: int | None = _GP["fit_subset"].default  # fit on at most this many samples (null: all)


@dataclass
class PolicyConfig:
    """Keyword arguments of :func:`fleet_rl.pilco.make_policy` (``spec``, ``generator`` per run);
    the defaults are ``make_policy``'s own, with the paper's 10 basis functions."""

    _target_: str = "fleet_rl.pilco.make_policy"
    num_basis: int = 10
    squash: Squash = Squash(_POLICY["squash"].default)
    form: PolicyForm = PolicyForm(_POLICY["form"].default)
    trig_lengthscale: float = _POLICY["trig_lengthscale"].default  # initial length-scale of the sin/cos inputs
    noisy_input: bool = _POLICY["noisy_input"].default  # plan with half the GP noise variance on the policy's input


@dataclass
class OptimConfig:
    """Policy search (:func:`fleet_rl.pilco.search.optimise_with_restarts` around
    :func:`~fleet_rl.pilco.search.optimise_policy`); every default but ``restarts`` is theirs."""

    method: Method = Method(_SEARCH["method"].default)
    iterations: int = _SEARCH["iterations"].default  # L-BFGS iterations; line searches for minimize; Adam steps
    lr: float = _SEARCH["lr"].default
    restarts: int = 3  # fresh policies tried when a search ends on the plateau or its start cannot be rolled out
    plateau: float = _RESTARTS["plateau"].default  # the expected return below which a search counts as stuck
    unit_steps: bool = _SEARCH["unit_steps"].default  # L-BFGS line searches start at the full step after the first
    # torch.compile the rollout steps: faster per step after a one-off compile, equal to eager to rounding;
    # opt-in: on a whole trial its compile time is not repaid (docs/benchmarks.md, "Lockstep trials, measured")
    compile: bool = _SEARCH["compile"].default


@dataclass
class ExperimentConfig:
    name: str = "none"
    learners: list[int] | None = field(default_factory=lambda: [0])  # null: every agent
    policies: Policies = Policies.shared
    data: DataSharing = DataSharing.all
    sweep_agent: int | None = None
    sweep_param: str = "mass"


@dataclass
class PretrainConfig:
    """Budget of the fleet agents' own target-only PILCO runs (cart-pole); cached per seed."""

    episodes: int = II("episodes")
    horizon: int = II("horizon")
    iterations: int = II("optim.iterations")


@dataclass
class FleetConfig:
    """The members of a fleet built from a spread (``+experiment=fleet``; unused while ``size`` is null).

    ``size`` members (agent 0 first): every member has ``env.common`` and ``base``; the first
    ``size - 1`` (all ``size`` where ``dissimilar`` is null) have ``spread_param`` evenly from
    ``spread[0]`` to ``spread[1]``; the last one has ``base`` and ``dissimilar`` instead.

    ``arrival`` says when they join (:class:`~fleet_rl.fleet.sharing.Arrival`): ``together``;
    ``newcomers``, where members ``0 ... newcomers - 1`` join the others after those have learned
    alone for ``experience`` episodes (their own PILCO runs, cached as the fleet agents'
    pre-training is, with ``pretrain.horizon`` and ``pretrain.iterations``); or ``staggered``,
    where member ``j`` joins at episode ``j * stagger``.
    """

    size: int | None = None
    spread_param: str = "mass"
    spread: list[float] = field(default_factory=lambda: [0.5, 2.5])
    base: dict[str, Any] = field(default_factory=dict)
    dissimilar: dict[str, Any] | None = None
    strategy: str = "none"  # the strategy group's name (a label of the rows)
    top_k: int = 2  # experiment.data=top_k: partners per learner (capped at the other agents' number)
    select_episodes: int = 1  # top_k: the selection fit sees each agent's newest this many episodes
    arrival: Arrival = Arrival.together  # when the members join: together, newcomers or staggered
    newcomers: int = 1  # arrival=newcomers: members 0 ... newcomers - 1 join the experienced others
    experience: int = 5  # arrival=newcomers: learned episodes the others have had alone before they join
    stagger: int = 2  # arrival=staggered: member j joins at episode j * stagger


@dataclass
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    seed: int = 0
    trials: int = 1  # seeds seed ... seed + trials - 1, run side by side in lockstep in one process
    episodes: int = 7  # learned episodes after the random one
    horizon: int = 40  # steps per episode and planning horizon
    mass_grid: list[float] | None = None  # values of experiment.sweep_param for agent experiment.sweep_agent
    cache_dir: str = "${hydra:runtime.cwd}/outputs/cache"
    stop_after_episode: int | None = None  # stop (as if killed) once this episode is checkpointed
    progress: bool | None = None  # progress bars (default: only when stderr is a terminal)
    threads: int = 0  # torch intra-op threads (0: torch's default)
    device: str = "cpu"  # where the policy search's rollouts run ("cuda", "cuda:1"); models are fitted on the CPU


def register_configs() -> None:
    """Store the schema as ``fleet_rl_schema`` (first entry of ``conf/config.yaml``'s defaults)."""
    ConfigStore.instance().store(name="fleet_rl_schema", node=Config)


register_configs()  # importing the schemas makes them known to Hydra, as config.yaml's defaults need
