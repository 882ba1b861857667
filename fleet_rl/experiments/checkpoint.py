"""A run directory's checkpoint: what a run needs to continue exactly where it stopped.

The checkpoint (:data:`CHECKPOINT`, a :mod:`fleet_rl.fleet.state` file) holds the rows written so
far, the current trials' data, policies' ``state_dict``\\ s, the models' hyperparameters, the RNG
states and every finished trial's real episodes (:func:`load_samples`). It is keyed by a hash of
the result-relevant config (:func:`config_hash`): a run directory holding a different
configuration's checkpoint is an error, not a silent mix.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from fleet_rl.errors import RunDirectoryError
from fleet_rl.fleet.state import FORMAT, episodes_from_state, read_checkpoint, stable_hash

__all__ = ["CHECKPOINT", "config_hash", "load_samples"]

CHECKPOINT = "checkpoint.pt"

# keys that do not change the results (how long to run, how to show progress, where the cache is)
_NOT_RESULTS = ("stop_after_episode", "progress", "cache_dir")


def config_hash(cfg: DictConfig) -> str:
    """Hash of everything in ``cfg`` that can change the results."""
    c = OmegaConf.to_container(cfg, resolve=False, enum_to_str=True)
    for k in _NOT_RESULTS:
        c.pop(k, None)
    c = OmegaConf.to_container(OmegaConf.create(c), resolve=True)
    return stable_hash({"format": FORMAT, "config": c})


def load_samples(run_dir: str | Path) -> list[dict]:
    """The real episodes of a run directory's finished trials, in trial order.

    Returns:
        One dict per finished trial that kept its samples: ``trial`` (its sweep index in the run),
        ``seed``,
        ``mass_b`` (the swept pole mass of a ``correlation_sweep`` trial, else ``None``) and
        ``episodes``, the learners' episodes by agent, episode 0 the random one:
        ``{agent: [Episode(states [H + 1, S], actions [H, U], rewards [H]), ...]}``. A fleet member that joined
        with experience (``fleet.arrival=newcomers``) has its own earlier episodes first, its
        random one among them. Trials whose
        checkpoint holds no samples are left out.

    Raises:
        RunDirectoryError: ``run_dir`` holds no checkpoint.
    """
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        raise RunDirectoryError(f"no {CHECKPOINT} in {run_dir}")
    state = read_checkpoint(path)
    return [
        {
            "trial": t["trial"],
            "seed": t.get("seed"),
            "mass_b": t["mass_b"],
            "episodes": {int(a): episodes_from_state(e) for a, e in t["episodes"].items()},
        }
        for t in state.get("samples", [])
    ]
