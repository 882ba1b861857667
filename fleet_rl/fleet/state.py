"""The state of learning as files: torch tensors and plain containers, saved atomically.

A run's checkpoint and a fleet agent's pre-training cache entry are one ``torch.save`` file each
(written atomically, read back ``weights_only``). They hold episodes (:func:`episodes_to_state`),
RNG states (:func:`rng_state`: a numpy ``Generator``'s bit-generator state and a torch
``Generator``'s), ``state_dict``\\ s and rows, and are keyed by a hash (:func:`stable_hash`) of what
made them, so that a file of another configuration or layout (:data:`FORMAT`) is an error, not a
silent mix.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np
import torch

from fleet_rl._files import atomic_write_bytes
from fleet_rl.errors import RunDirectoryError
from fleet_rl.pilco.episodes import Episode

__all__ = [
    "FORMAT",
    "OWN_DIRECTORY",
    "stable_hash",
    "save_state",
    "load_state",
    "read_checkpoint",
    "episodes_to_state",
    "episodes_from_state",
    "rng_state",
    "set_rng_state",
    "module_state",
]

FORMAT = 3  # layout version of the checkpoint: a file of another version stops the run with one line
_FIELDS = ("states", "actions", "rewards")

# the way out named by the errors of a run directory that another run holds or started
OWN_DIRECTORY = (
    "give this run a directory of its own (hydra.run.dir, or in a sweep a hydra.sweep.subdir that names "
    "what the jobs differ in)"
)


def stable_hash(obj) -> str:
    """sha256 of the canonical JSON of ``obj``."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def save_state(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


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


def rng_state(rng: np.random.Generator, gen: torch.Generator) -> dict:
    return {"numpy": rng.bit_generator.state, "torch": gen.get_state()}


def set_rng_state(state: dict, rng: np.random.Generator, gen: torch.Generator) -> None:
    rng.bit_generator.state = state["numpy"]
    gen.set_state(state["torch"])


def module_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """``module``'s ``state_dict`` as detached copies (a policy's, for a checkpoint or cache entry)."""
    return {k: v.detach().clone() for k, v in module.state_dict().items()}
