"""Per-episode checkpoints: what a run needs to continue exactly where it stopped.

A checkpoint is one ``torch.save`` file (written atomically) holding the rows written so far, the
current trials' data, policies' ``state_dict``\\ s, the RNG states (each trial's numpy ``Generator``
bit-generator state and torch ``Generator``) and, for the record, the last models'
hyperparameters and every finished trial's real episodes (:func:`load_samples`). It is keyed by
a hash of the result-relevant config: a run directory holding a different configuration's
checkpoint is an error, not a silent mix.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from fleet_rl.errors import RunDirectoryError
from fleet_rl.fleet.results import atomic_write_bytes
from fleet_rl.pilco.loop import Episode

__all__ = [
    "CHECKPOINT",
    "config_hash",
    "stable_hash",
    "save_state",
    "load_state",
    "read_checkpoint",
    "episodes_to_state",
    "episodes_from_state",
    "load_samples",
    "rng_state",
    "set_rng_state",
]

CHECKPOINT = "checkpoint.pt"
FORMAT = 3  # layout version of the checkpoint: a file of another version stops the run with one line
_FIELDS = ("states", "actions", "rewards")

# keys that do not change the results (how long to run, how to show progress, where the cache is)
_NOT_RESULTS = ("stop_after_episode", "progress", "cache_dir")


def stable_hash(obj) -> str:
    """sha256 of the canonical JSON of ``obj``."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def config_hash(cfg: DictConfig) -> str:
    """Hash of everything in ``cfg`` that can change the results."""
    c = OmegaConf.to_container(cfg, resolve=False, enum_to_str=True)
    for k in _NOT_RESULTS:
        c.pop(k, None)
    c = OmegaConf.to_container(OmegaConf.create(c), resolve=True)
    return stable_hash({"format": FORMAT, "config": c})


def save_state(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


# the way out named by the errors of a run directory that another run holds or started
OWN_DIRECTORY = (
    "give this run a directory of its own (hydra.run.dir, or in a sweep a hydra.sweep.subdir that names "
    "what the jobs differ in)"
)


@contextlib.contextmanager
def file_lock(path: Path, wait: bool):
    """Hold an exclusive ``flock`` on ``path``'s ``.lock`` file; yields whether it was taken.

    With ``wait=False`` it yields ``False`` at once if another process holds the lock. The lock dies
    with its process, so a killed holder never leaves it stale.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def load_state(path: Path, expected_hash: str) -> dict | None:
    """The checkpoint at ``path`` (``None`` if there is none).

    Raises:
        RunDirectoryError: the checkpoint belongs to another configuration or format.
    """
    if not path.exists():
        return None
    state = read_checkpoint(path)
    if state.get("format") != FORMAT:
        raise RunDirectoryError(
            f"{path} is a checkpoint of format {state.get('format')}, this version reads format {FORMAT}: "
            f"move it away, or {OWN_DIRECTORY}"
        )
    if state.get("config_hash") != expected_hash:
        message = f"{path} holds a run of a different configuration: {OWN_DIRECTORY}, or delete that directory"
        raise RunDirectoryError(message)
    return state


def read_checkpoint(path: Path) -> dict:
    """The dict in the checkpoint file ``path`` (loaded ``weights_only``).

    Raises:
        RunDirectoryError: one line naming the file, if it is truncated, corrupt or not a checkpoint.
    """
    try:
        state = torch.load(path, weights_only=True)
    except Exception as err:  # a truncated zip, a pickle that weights_only refuses, an unreadable file, ...
        text = str(err).strip()
        if isinstance(err, EOFError):
            reason = "empty or truncated"
        elif text.startswith("Weights only load failed"):  # its advice (weights_only=False) is not ours to give
            reason = "not a file that torch.load(weights_only=True) reads"
        else:
            reason = text.splitlines()[0][:160] if text else type(err).__name__
        raise RunDirectoryError(
            f"{path} cannot be read as a checkpoint ({reason}): move it away to start afresh, or {OWN_DIRECTORY}"
        ) from None
    if not isinstance(state, dict):
        message = f"{path} is not a fleet_rl checkpoint: move it away to start afresh, or {OWN_DIRECTORY}"
        raise RunDirectoryError(message)
    return state


def episodes_to_state(episodes: list[Episode]) -> list[dict]:
    return [
        {k: torch.from_numpy(np.ascontiguousarray(getattr(e, k), dtype=np.float64)) for k in _FIELDS} for e in episodes
    ]


def episodes_from_state(items: list[dict]) -> list[Episode]:
    return [Episode(**{k: v.numpy().copy() for k, v in d.items()}) for d in items]


def load_samples(run_dir: str | Path) -> list[dict]:
    """The real episodes of a run directory's finished trials, in trial order.

    Returns:
        One dict per finished trial that kept its samples: ``trial`` (its sweep index in the run),
        ``seed``,
        ``mass_b`` (the swept pole mass of a ``correlation_sweep`` trial, else ``None``) and
        ``episodes``, the learners' episodes by agent, episode 0 the random one:
        ``{agent: [Episode(states [H + 1, S], actions [H, U], rewards [H]), ...]}``. Trials whose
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


def rng_state(rng: np.random.Generator, gen: torch.Generator) -> dict:
    return {"numpy": rng.bit_generator.state, "torch": gen.get_state()}


def set_rng_state(state: dict, rng: np.random.Generator, gen: torch.Generator) -> None:
    rng.bit_generator.state = state["numpy"]
    gen.set_state(state["torch"])
