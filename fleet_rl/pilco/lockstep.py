"""Lockstep execution: independent PILCO problems run side by side, their rollouts batched.

A PILCO run is mostly rollouts through the model, each a few thousand small tensor operations whose
per-operation overhead, not the ``[n, n]`` algebra, sets the cost at ``n <= 300``. Independent
problems of the same shape (the seeds of an experiment, the policies of one trial, the masses of a
sweep, the fleet agents' pre-training) can share that overhead: :func:`lockstep_map` runs each
problem's whole program (its trial loop, its policy search with its own optimiser state, line
search and stopping rule) in a thread of its own, and every rollout a problem asks for
(:func:`evaluate_returns`) waits until every running problem is waiting too. The waiting requests
are then grouped by shape and each group is evaluated in one batched rollout
(:func:`~fleet_rl.pilco.rollout.rollout` with a :class:`~fleet_rl.pilco.policy.PolicyBatch` and
stacked GP terms); each problem gets back its own value and gradient and goes on. A problem that
has stopped asks for nothing more, so it is no longer evaluated.

Every batched operation of the rollout gives each problem the same bits as the problem alone (CPU,
float64, any thread count; ``tests/test_lockstep.py``), so a problem's result does not depend on
which others ran with it, or when: the threads only decide which requests meet in a batch.

References:
    M. Balandat et al. BoTorch: a framework for efficient Monte-Carlo Bayesian optimization.
    NeurIPS 2020 (batched multi-start L-BFGS-B with per-restart state).
"""

from __future__ import annotations

import contextlib
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import torch

from fleet_rl._blas import strict_blas
from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms, stack_terms
from fleet_rl.pilco.policy import PolicyBatch
from fleet_rl.pilco.rollout import RolloutError, TaskSpec, rollout

__all__ = ["Request", "evaluate_returns", "lockstep_map", "waiting_outside", "LockstepStats", "stats"]

T = TypeVar("T")
_local = threading.local()


@dataclass
class Request:
    """One problem's rollout: the expected return of ``policy`` through ``gp`` (and its gradient).

    ``device``: where the (batched) rollout runs, e.g. ``"cuda"``; ``None`` runs it where the policy
    and terms are. The value and gradients come back to the policy's device either way, so the
    problem's optimiser never leaves the CPU.
    """

    policy: torch.nn.Module
    gp: PredictiveTerms
    spec: TaskSpec
    horizon: int
    grad: bool = True
    compile: bool = False
    device: torch.device | str | None = None

    def key(self) -> tuple:
        """Requests with equal keys are evaluated in one batch."""
        s, g = self.spec, self.gp
        spec_key = (
            s.state_dim,
            s.angles,
            s.gp_inputs,
            s.policy_inputs,
            tuple(s.tip.flatten().tolist()),
            tuple(s.target.tolist()),
            s.u_max,
            s.reward_width,
            tuple(s.start_mean.tolist()),
            tuple(s.start_cov.flatten().tolist()),
        )
        gp_key = tuple(None if getattr(g, f) is None else tuple(getattr(g, f).shape) for f in g.__dataclass_fields__)
        device = None if self.device is None else str(torch.device(self.device))
        return (spec_key, self.horizon, self.grad, self.compile, device, self.policy.signature(), gp_key)


@dataclass
class LockstepStats:
    """How many batched rollouts ran and how many problem rollouts they held (for benchmarks)."""

    batches: int = 0
    problems: int = 0
    seconds: float = 0.0  # wall time inside the batched rollouts
    sizes: dict[int, int] = field(default_factory=dict)

    def record(self, b: int, seconds: float) -> None:
        self.batches += 1
        self.problems += b
        self.seconds += seconds
        self.sizes[b] = self.sizes.get(b, 0) + 1


stats = LockstepStats()


def _params(policy) -> list[torch.Tensor]:
    return [p for p in policy.parameters() if p.requires_grad]


def _evaluate(requests: Sequence[Request]) -> list:
    """``(value [], grads)`` or the exception, per request (all of one :meth:`Request.key`)."""
    r0 = requests[0]
    if len(requests) > 1:
        _warn_unless_strict()
    params = [_params(r.policy) for r in requests]
    t0 = time.perf_counter()
    try:
        with torch.set_grad_enabled(r0.grad):
            gps = stack_terms([r.gp for r in requests])  # stacked alone too: one memory layout for every batch
            policies = PolicyBatch([r.policy for r in requests], device=r0.device)
            spec = r0.spec
            if r0.device is not None:
                gps, spec = gps.to(r0.device), spec.to(r0.device)
            rewards, _, _ = rollout(policies, gps, spec, r0.horizon, compile=r0.compile)
            values = rewards.sum(-1).to(r0.policy.u_max.device)  # [B]
            if r0.grad:
                flat = [p for ps in params for p in ps]
                grads = torch.autograd.grad(-values.sum(), flat, allow_unused=True)
    except MomentMatchingError as err:
        if len(requests) == 1:
            return [err]
        return [_evaluate([r])[0] for r in requests]  # which problem failed, and each one's own result
    finally:
        stats.record(len(requests), time.perf_counter() - t0)
    if not r0.grad:
        return [(v, None) for v in values.detach()]
    out, i = [], 0
    for v, ps in zip(values.detach(), params, strict=True):
        g = [torch.zeros_like(p) if gi is None else gi for p, gi in zip(ps, grads[i : i + len(ps)], strict=True)]
        i += len(ps)
        finite = all(bool(torch.isfinite(x).all()) for x in g)
        out.append((v, g) if finite else RolloutError("non-finite policy gradient"))
    return out


def _warn_unless_strict() -> None:
    """Warn once if MKL computes in its default mode, where batched results can differ in the last bits."""
    if _warned or not torch.backends.mkl.is_available() or strict_blas():
        return
    _warned.append(True)
    warnings.warn(
        "MKL is not in its AUTO,STRICT mode (torch computed before fleet_rl was imported, or MKL_CBWR says "
        "otherwise): lockstep results may differ from single runs in the last bits; import fleet_rl first",
        RuntimeWarning,
        stacklevel=3,
    )


_warned: list[bool] = []


class _Coordinator:
    """Counts the running problem threads and evaluates the waiting requests once none is running."""

    def __init__(self):
        self.cond = threading.Condition()
        self.running = 0
        self.pending: list[tuple[Request, list]] = []

    def _drain(self) -> None:
        """With the lock held: evaluate every waiting request if no problem is running."""
        while self.running == 0 and self.pending:
            batch, self.pending = self.pending, []
            groups: dict[tuple, list[tuple[Request, list]]] = {}
            for req, slot in batch:
                groups.setdefault(req.key(), []).append((req, slot))
            for items in groups.values():
                try:
                    results = _evaluate([req for req, _ in items])
                except BaseException as err:  # a bug, not a failed rollout: every requester re-raises it
                    results = [err] * len(items)
                for (_, slot), res in zip(items, results, strict=True):
                    slot.append(res)
            self.running += len(batch)  # the requesters go on
            self.cond.notify_all()

    def request(self, req: Request):
        slot: list = []
        with self.cond:
            self.pending.append((req, slot))
            self.running -= 1
            self._drain()
            while not slot:
                self.cond.wait()
        return slot[0]

    def leave(self) -> None:
        with self.cond:
            self.running -= 1
            self._drain()

    def join(self, n: int = 1) -> None:
        with self.cond:
            self.running += n


def evaluate_returns(request: Request):
    """The expected return ``V = Σ_t E[R(s_t)]`` (a 0-dim tensor) of ``request`` and its gradient.

    Inside :func:`lockstep_map` the request waits for the other problems' and is evaluated in a
    batch with them; elsewhere at once, alone. Either way the result is the same, bit for bit.

    Returns:
        ``(value [], grads)``: ``grads`` holds ``d(-V)/dp`` for the policy's trained parameters
        (``None`` for ``request.grad=False``).

    Raises:
        MomentMatchingError: the rollout (or its gradient) is not finite, or a covariance is not
            positive definite: the same error as the problem's own rollout raises.
    """
    coord = getattr(_local, "coordinator", None)
    result = _evaluate([request])[0] if coord is None else coord.request(request)
    if isinstance(result, BaseException):
        raise result
    return result


@contextlib.contextmanager
def waiting_outside():
    """Mark the calling thread as waiting on something outside its lockstep (a lock that another
    process holds, say) for the ``with`` block: meanwhile it counts as not running, so the other
    problems' rollouts are evaluated without it. Without this, a problem blocked that way would hold
    back every batch of its lockstep, and two processes waiting on each other's locks would stall
    for ever. Outside :func:`lockstep_map` it does nothing."""
    coord = getattr(_local, "coordinator", None)
    if coord is None:
        yield
        return
    coord.leave()
    try:
        yield
    finally:
        coord.join()


def lockstep_map(fn: Callable[[T], object], items: Sequence[T]) -> list:
    """``[fn(item) for item in items]``, each call in a thread of its own, their rollouts batched.

    Called inside another :func:`lockstep_map` (a trial running its policies side by side), the new
    calls join the same batches. The results come back in ``items``' order; the first exception
    (in that order) is re-raised once every call has ended. With one item ``fn`` runs in the calling
    thread's lockstep (or alone), without a thread.
    """
    items = list(items)
    outer = getattr(_local, "coordinator", None)
    if len(items) == 1:
        return [fn(items[0])]
    coord = outer if outer is not None else _Coordinator()
    results: list = [None] * len(items)
    errors: list = [None] * len(items)

    def body(i: int) -> None:
        _local.coordinator = coord
        try:
            results[i] = fn(items[i])
        except BaseException as err:  # re-raised in the caller
            errors[i] = err
        finally:
            coord.leave()

    coord.join(len(items))
    threads = [threading.Thread(target=body, args=(i,), daemon=True) for i in range(len(items))]
    if outer is not None:
        coord.leave()  # the caller waits for its calls instead of running
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if outer is not None:
        coord.join()
    for err in errors:
        if err is not None:
            raise err
    return results
