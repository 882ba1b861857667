"""Keep freed heap memory in the process instead of returning it to the kernel (glibc only).

A rollout step allocates and frees the same ``[P, n, n]`` blocks (several MB each) over and over.
With glibc's defaults a freed block at the top of the heap can be given back to the kernel (trimmed)
and the next allocation then faults its pages in again, zero-filled. Raising ``M_TOP_PAD`` keeps
that much free memory at the top of the heap, so the next allocation reuses pages that are already
mapped. Values are unchanged: only where the memory comes from differs. PyTorch's
performance-tuning guide suggests a caching allocator (jemalloc, tcmalloc) on CPU for the same
reason; this is the simplest form of it, with glibc's own ``mallopt``. ``scripts/bench.py moments``
reports the peak memory and speed with and without it (``docs/benchmarks.md``).

Lockstep runs many problem threads in one process, and glibc gives threads heaps (arenas) of
their own, up to eight per core, each keeping its own top pad and its own fragments: a lockstep
run of 80 problems can grow by many GB that way. So the same call also caps the arenas at
:data:`ARENA_MAX` (as ``MALLOC_ARENA_MAX`` does; one set in the environment is left alone). The
problem threads mostly wait for each other, so sharing a heap costs them little.

The entry points (the experiment runner, the benchmarks) call it; importing the package changes
nothing, so a library user opts in by calling :func:`keep_freed_memory` once.
``FLEET_RL_MALLOC=default`` in the environment turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["ARENA_MAX", "keep_freed_memory"]

_M_TOP_PAD = -2  # from glibc's malloc.h
_M_ARENA_MAX = -8
TOP_PAD_BYTES = 256 * 1024 * 1024
ARENA_MAX = 2
_done: bool | None = None


def keep_freed_memory(top_pad: int = TOP_PAD_BYTES) -> bool:
    """Ask glibc to keep ``top_pad`` bytes of freed memory mapped and to use at most
    :data:`ARENA_MAX` heaps (once per process).

    Returns whether the setting took effect (``False`` off Linux/glibc, or when
    ``FLEET_RL_MALLOC=default``). Only the first call of a process applies its ``top_pad``.

    Raises:
        ValueError: ``top_pad`` is not an ``int`` in ``[0, 2**31)`` (glibc takes a C ``int``).
    """
    if isinstance(top_pad, bool) or not isinstance(top_pad, int) or not 0 <= top_pad < 2**31:
        raise ValueError(f"top_pad must be an int in [0, 2**31) bytes, got {top_pad!r}")
    global _done
    if _done is not None:
        return _done
    _done = False
    if os.environ.get("FLEET_RL_MALLOC", "").lower() == "default" or not sys.platform.startswith("linux"):
        return _done
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl): leave the allocator alone
        return _done
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    _done = bool(mallopt(_M_TOP_PAD, int(top_pad)))
    if "MALLOC_ARENA_MAX" not in os.environ:
        mallopt(_M_ARENA_MAX, ARENA_MAX)
    return _done
