"""Small input checks shared by the package; each raises a one-line ``ValueError``."""

from __future__ import annotations

import math
from enum import Enum

import torch


def as_float64(x, name: str, ndim: int | None = None) -> torch.Tensor:
    """Return ``x`` as a float64 tensor, checking its rank and that it is finite."""
    t = torch.as_tensor(x, dtype=torch.float64)
    if ndim is not None and t.dim() != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains NaN or inf")
    return t


def gaussian_input(mean: torch.Tensor, cov: torch.Tensor, name: str = "cov") -> None:
    """Raise unless ``mean [B, D]`` and ``cov [B, D, D]`` are finite and every ``cov[b]`` is symmetric
    and positive semi-definite (to a relative tolerance of 1e-10 of its largest entry)."""
    if not (torch.isfinite(mean).all() and torch.isfinite(cov).all()):
        raise ValueError(f"the input mean or {name} contains NaN or inf")
    scale = cov.abs().amax(dim=(-2, -1)).clamp_min(torch.finfo(cov.dtype).tiny)
    asym = (cov - cov.mT).abs().amax(dim=(-2, -1)) / scale
    if (asym > 1e-10).any():
        raise ValueError(f"{name} must be symmetric (relative asymmetry {asym.max().item():.1e})")
    low = torch.linalg.eigvalsh(cov).amin(dim=-1) / scale
    if (low < -1e-10).any():
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {low.min().item():.2e} relative)")


def positive(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def non_negative(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a non-negative number, got {value!r}") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return v


def one_of(value, options: type[Enum], name: str) -> str:
    """The plain string value of ``value`` (a string or a member of the ``options`` enum), raising
    unless it names one of the ``options``."""
    try:
        return options(getattr(value, "value", value)).value
    except ValueError:
        raise ValueError(f"{name} must be one of {[o.value for o in options]}, got {value!r}") from None


def finite_nonzero(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and != 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a non-zero number, got {value!r}") from None
    if not math.isfinite(v) or v == 0:
        raise ValueError(f"{name} must be a non-zero finite number, got {value!r}")
    return v


REJECTED_LOSS = 1e6  # loss reported for an L-BFGS trial point where the objective is not defined


def rollout_device(device: str, name: str = "device") -> str | None:
    """``device`` checked for running rollouts: ``None`` for the CPU, else its canonical name.

    Raises a one-line ``ValueError`` for a string torch cannot parse, a device type other than
    ``cpu`` or ``cuda``, or a CUDA device that this torch build or machine does not have.
    """
    try:
        dev = torch.device(str(device))
    except RuntimeError as err:
        raise ValueError(f"{name} must be 'cpu', 'cuda' or 'cuda:<index>', got {device!r}") from err
    if dev.type == "cpu":
        return None
    if dev.type != "cuda":
        raise ValueError(f"{name} must be 'cpu', 'cuda' or 'cuda:<index>', got {device!r}")
    if not torch.cuda.is_available():
        raise ValueError(f"{name}={device} but torch sees no CUDA device (torch.cuda.is_available() is False)")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"{name}={device} but torch sees {torch.cuda.device_count()} CUDA device(s)")
    return str(dev)


def finite_grads(params) -> bool:
    """Whether every gradient of ``params`` that exists is finite."""
    return all(p.grad is None or torch.isfinite(p.grad).all() for p in params)


def reject_trial_point(opt: torch.optim.Optimizer) -> torch.Tensor:
    """The loss for a line-search trial point where the objective (or its gradient) is not finite.

    A very poor, finite value with zero gradient, so that the strong-Wolfe line search contracts the
    step instead of feeding NaN to the optimiser (pilco-matlab's ``minimize`` pulls such steps back).
    """
    opt.zero_grad(set_to_none=False)
    return torch.tensor(REJECTED_LOSS, dtype=torch.float64)
