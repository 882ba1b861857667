"""Bitwise-reproducible BLAS: MKL's results independent of where in memory an array lies.

Intel MKL may pick kernels by the alignment of their operands, so the same small matrix product
can round differently when it is the first or the second matrix of a batch. Lockstep batching
(:mod:`fleet_rl.pilco.lockstep`) promises each problem the bits it gets alone, so fleet_rl asks
MKL for its conditional numerical reproducibility mode ``AUTO,STRICT`` (as the environment
variable ``MKL_CBWR=AUTO,STRICT`` does), which removes that dependence. The mode can only be set
before MKL's first computation in the process: importing ``fleet_rl`` before computing with torch
does it; :func:`strict_blas` says whether it holds.
"""

from __future__ import annotations

import ctypes
import os

import torch

__all__ = ["strict_blas", "request_strict_blas"]

_AUTO, _STRICT, _ALL = 2, 0x10000, -1  # MKL_CBWR_AUTO, MKL_CBWR_STRICT, MKL_CBWR_ALL
_state: dict[str, bool] = {}


def _mkl():
    if not torch.backends.mkl.is_available():
        return None
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so"))
        return lib if hasattr(lib, "mkl_serv_cbwr_set") and hasattr(lib, "mkl_serv_cbwr_get") else None
    except OSError:
        return None


def request_strict_blas() -> bool:
    """Switch MKL to ``AUTO,STRICT`` unless it has computed or ``MKL_CBWR`` is set; return :func:`strict_blas`."""
    if "MKL_CBWR" not in os.environ:  # a user's own choice stands
        os.environ["MKL_CBWR"] = "AUTO,STRICT"  # for child processes
        lib = _mkl()
        if lib is not None:
            lib.mkl_serv_cbwr_set(_AUTO | _STRICT)  # fails (harmlessly) once MKL has computed
    _state.pop("strict", None)
    return strict_blas()


def strict_blas() -> bool:
    """Whether MKL runs in ``AUTO,STRICT`` mode (``False`` without MKL: then nothing is promised)."""
    if "strict" not in _state:
        lib = _mkl()
        _state["strict"] = bool(lib is not None and lib.mkl_serv_cbwr_get(_ALL) & _STRICT)
    return _state["strict"]
