"""Small input checks shared by the package; each raises a one-line ``ValueError``."""

from __future__ import annotations

import math
import operator
from enum import Enum

import numpy as np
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


def brief(value) -> str:
    """A one-line description of ``value`` for an error message: its ``repr`` when that is one short
    line, else its type (and a tensor's shape and dtype)."""
    text = repr(value)
    if "\n" not in text and len(text) <= 60:
        return text
    shape = getattr(value, "shape", None)
    if shape is not None:
        return f"a {type(value).__name__} of shape {tuple(shape)} and dtype {getattr(value, 'dtype', '?')}"
    return f"a {type(value).__name__}"


def _real(value, name: str, what: str) -> float:
    """``value`` as a float; booleans, strings and ``None`` are refused, not converted."""
    if value is None or isinstance(value, bool | str):
        raise ValueError(f"{name} must be {what}, got {brief(value)}")
    try:
        return float(value)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"{name} must be {what}, got {brief(value)}") from None


def check_gaussian_batch(mean: torch.Tensor, cov: torch.Tensor, d: int) -> None:
    """Raise unless ``mean`` is ``[B, d]`` and ``cov`` ``[B, d, d]`` (floating-point tensors, ``B >= 1``)
    and they pass :func:`gaussian_input`."""
    if not (isinstance(mean, torch.Tensor) and isinstance(cov, torch.Tensor)):
        raise ValueError(f"mean and cov must be tensors, got {brief(mean)}, {brief(cov)}")
    if not (mean.is_floating_point() and cov.is_floating_point()):
        raise ValueError(f"mean and cov must be floating-point tensors, got {mean.dtype}, {cov.dtype}")
    ranks = mean.dim() == 2 and cov.dim() == 3
    if not ranks or mean.shape[1] != d or cov.shape[1:] != (d, d) or cov.shape[0] != mean.shape[0]:
        shapes = f"{tuple(mean.shape)}, {tuple(cov.shape)}"
        raise ValueError(f"mean must be [B, {d}] and cov [B, {d}, {d}], got {shapes}")
    if mean.shape[0] == 0:
        raise ValueError("mean and cov hold no input distribution (B = 0)")
    gaussian_input(mean, cov)


def positive(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and > 0."""
    v = _real(value, name, "a positive finite number")
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {brief(value)}")
    return v


def non_negative(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and >= 0."""
    v = _real(value, name, "a non-negative finite number")
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a non-negative finite number, got {brief(value)}")
    return v


def finite_nonzero(value, name: str) -> float:
    """Return ``value`` as a float, raising unless it is finite and != 0."""
    v = _real(value, name, "a non-zero finite number")
    if not math.isfinite(v) or v == 0:
        raise ValueError(f"{name} must be a non-zero finite number, got {brief(value)}")
    return v


def integer(value, name: str, minimum: int | None = None) -> int:
    """Return ``value`` as an int (a Python, NumPy or one-element integer tensor value), raising for
    booleans, floats, strings, and values below ``minimum``."""
    what = "an integer" if minimum is None else f"an integer >= {minimum}"
    if isinstance(value, bool):
        raise ValueError(f"{name} must be {what}, got {brief(value)}")
    try:
        v = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be {what}, got {brief(value)}") from None
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be {what}, got {brief(value)}")
    return v


def flag(value, name: str) -> bool:
    """Return ``value`` if it is a boolean (Python or NumPy), raising for anything else."""
    if isinstance(value, bool | np.bool_):
        return bool(value)
    raise ValueError(f"{name} must be True or False, got {brief(value)}")


def one_of(value, options: type[Enum], name: str) -> str:
    """The plain string value of ``value`` (a string or a member of the ``options`` enum), raising
    unless it names one of the ``options``."""
    try:
        return options(getattr(value, "value", value)).value
    except ValueError:
        raise ValueError(f"{name} must be one of {[o.value for o in options]}, got {brief(value)}") from None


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
