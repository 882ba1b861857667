"""The cart-pole fleet's pre-training: each fleet agent first learns by target-only PILCO.

Its samples (the random episode and its learned episodes) are what it shares with the target. They
are computed once per seed and cached on disk, keyed by a hash of everything that determines them
(the agent's parameters, the budget, the model, policy and policy-search settings, the seed), so
that ``all_agents`` and ``most_similar`` runs (and reruns) reuse them. Cache files are written
atomically. Runs that need the same entries at once share the work: each entry is computed under an
exclusive ``flock`` on its ``.lock`` file, a run takes the entries no other run is computing, and
waits for the others' only when nothing else is left (a lock dies with its process, so a killed
run's entry is taken over, and continued from its last finished episode). ``flock`` coordinates
processes on one machine; on a cluster whose nodes share the cache over NFS it may not, and runs
then compute the same entry twice (identical files).
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from fleet_rl._checks import rollout_device
from fleet_rl._files import file_lock
from fleet_rl.errors import RunDirectoryError
from fleet_rl.fleet.agents import FleetEnv
from fleet_rl.fleet.loop import Seeding, Trial, TrialSetup
from fleet_rl.fleet.sharing import DataSharing, Policies
from fleet_rl.fleet.state import (
    FORMAT,
    episodes_from_state,
    episodes_to_state,
    load_state,
    module_state,
    read_checkpoint,
    save_state,
    stable_hash,
)
from fleet_rl.pilco.episodes import Episode
from fleet_rl.pilco.lockstep import lockstep_map, waiting_outside

__all__ = ["PRETRAIN_VERSION", "entry_name", "pretrain_key", "pretrain_agent", "fleet_samples"]

log = logging.getLogger(__name__)

PRETRAIN_VERSION = 3  # bump when the pre-training procedure changes, to invalidate old cache entries


def _container(node) -> dict:
    return OmegaConf.to_container(node, resolve=True, enum_to_str=True)


def _model_cfg(cfg: DictConfig) -> DictConfig:
    model = OmegaConf.to_container(cfg.model, resolve=True, enum_to_str=True)
    model["coupling"] = "pooled"  # one agent: target-only PILCO
    return OmegaConf.create(model)


def _optim_cfg(cfg: DictConfig) -> DictConfig:
    optim = OmegaConf.to_container(cfg.optim, resolve=True, enum_to_str=True)
    optim["iterations"] = int(cfg.pretrain.iterations)
    return OmegaConf.create(optim)


def _device_entry(cfg: DictConfig) -> dict:
    """``{"device": ...}`` for a rollout device other than the CPU (whose key is the plain one)."""
    device = rollout_device(cfg.get("device", "cpu"))
    return {} if device is None else {"device": device}


def pretrain_key(cfg: DictConfig, fleet: FleetEnv, agent: int) -> str:
    """Hash of everything that determines fleet agent ``agent``'s pre-training samples."""
    settings = {
        "version": PRETRAIN_VERSION,
        "env": fleet.name,
        "agent": agent,
        "params": fleet.params[agent],
        "seed": int(cfg.seed),
        "pretrain": _container(cfg.pretrain),
        "model": _container(_model_cfg(cfg)),
        "policy": _container(cfg.policy),
        "optim": _container(_optim_cfg(cfg)),
        "threads": int(cfg.threads),
        **_device_entry(cfg),
    }
    return stable_hash(settings)


def pretrain_agent(
    cfg: DictConfig, fleet: FleetEnv, agent: int, partial: Path | None = None
) -> tuple[list[Episode], list[dict], dict]:
    """Target-only PILCO of ``agent`` in its own environment: its episodes, result rows and the
    ``state_dict`` of the policy it ends with.

    ``partial``: a file where the unfinished pre-training is checkpointed after every episode; an
    existing one (of the same key) is continued from its last finished episode, with the same
    result as an uninterrupted run.
    """
    setup = TrialSetup(
        fleet=fleet,
        learners=[agent],
        policies=Policies.shared,
        data=DataSharing.own,
        model=_model_cfg(cfg),
        policy=cfg.policy,
        optim=_optim_cfg(cfg),
        horizon=int(cfg.pretrain.horizon),
        seeding=Seeding(int(cfg.seed), 1 + agent),
        labels={"experiment": "pretrain", "env": fleet.name, "seed": int(cfg.seed)},
        progress=cfg.progress,
        device=rollout_device(cfg.get("device", "cpu")),
    )
    trial = Trial(setup)
    rows = []
    key = pretrain_key(cfg, fleet, agent)
    state = load_state(partial, key) if partial is not None else None
    if state is not None:
        trial.restore(state["trial"])
        rows = list(state["rows"])
        log.info(
            "pre-training fleet agent %d: continuing after episode %d (%s)", agent, trial.next_episode - 1, partial
        )
    while trial.next_episode <= int(cfg.pretrain.episodes):
        rows += trial.step()[0]
        r = rows[-1]
        log.info("pre-training fleet agent %d, episode %d: return %.2f", agent, r["episode"], r["return"])
        if partial is not None:
            save_state(partial, {"format": FORMAT, "config_hash": key, "trial": trial.snapshot(), "rows": rows})
    return trial.samples()[agent], rows, module_state(trial.policies[0])


def _load_entry(path: Path, key: str) -> tuple[list[Episode], dict | None]:
    entry = read_checkpoint(path)
    if entry.get("key") != key:
        raise RunDirectoryError(f"pre-training cache entry {path} does not match its key: delete it")
    return episodes_from_state(entry["episodes"]), entry.get("policy")


def entry_name(env: str, agent: int, seed: int, key: str = "*") -> str:
    """The file name of fleet agent ``agent``'s cache entry for ``seed`` (``key``: its
    :func:`pretrain_key`; the default ``"*"`` gives the glob pattern of every key's entry)."""
    return f"pretrain-{env}-agent{agent}-seed{seed}-{key if key == '*' else key[:16]}.pt"


def fleet_samples(
    cfg: DictConfig, fleet: FleetEnv, agents: list[int], cache_dir: Path, policies: dict | None = None
) -> dict[int, list[Episode]]:
    """The pre-trained samples of fleet ``agents``, from the cache or computed (and cached) now.

    ``policies``: a dict to receive each agent's policy ``state_dict`` at the end of its
    pre-training (``None`` for an entry cached without one), by agent.

    Entries that another run is computing are left to it while this run computes the rest; when
    only those are left, this run waits for them (and computes any whose run died).
    """
    entries = {}
    for a in agents:
        key = pretrain_key(cfg, fleet, a)
        entries[a] = key, Path(cache_dir) / entry_name(fleet.name, a, int(cfg.seed), key)
    out: dict[int, list[Episode]] = {}
    found: dict[int, dict | None] = {}  # the policies the entries end with (None: an entry without one)

    def take(a: int, wait: bool) -> bool:
        """Load or compute agent ``a``'s entry under its lock; ``False`` if another run holds it."""
        key, path = entries[a]
        with contextlib.ExitStack() as stack:
            with waiting_outside() if wait else contextlib.nullcontext():  # the other runs' rollouts go on
                taken = stack.enter_context(file_lock(path, wait))
            if not taken:
                return False
            if path.exists():
                out[a], found[a] = _load_entry(path, key)
                log.info("fleet agent %d: pre-trained samples from the cache (%s)", a, path)
                return True
            log.info("fleet agent %d: pre-training (target-only PILCO, %d episodes)", a, cfg.pretrain.episodes)
            partial = path.with_suffix(".partial")  # the unfinished pre-training, per episode
            episodes, rows, policy = pretrain_agent(cfg, fleet, a, partial)
            state = {"key": key, "params": fleet.params[a], "episodes": episodes_to_state(episodes), "rows": rows}
            save_state(path, {**state, "policy": policy})
            partial.unlink(missing_ok=True)
            out[a], found[a] = episodes, policy
            return True

    while len(out) < len(agents):
        pending = [a for a in agents if a not in out]
        # every free entry is taken, and their pre-trainings run side by side (lockstep)
        if not any(lockstep_map(lambda a: take(a, wait=False), pending)):
            take(pending[0], wait=True)  # all held by other runs: wait for one
    if policies is not None:
        policies.update({a: found[a] for a in agents})
    return {a: out[a] for a in agents}
