"""Policy search: maximise the moment-matched expected return with L-BFGS (or Adam).

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO. ICML 2011, §2.3 (analytic policy gradients).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters
from tqdm.auto import tqdm

from fleet_rl._checks import one_of, reject_trial_point
from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms
from fleet_rl.pilco.lockstep import Request, evaluate_returns, lockstep_map
from fleet_rl.pilco.minimize import EvaluationFailed, bfgs_minimize
from fleet_rl.pilco.rollout import TaskSpec, rollout

__all__ = ["Method", "SearchReport", "expected_return", "optimise_policy", "optimise_with_restarts"]

log = logging.getLogger(__name__)


class Method(str, Enum):
    """The policy search's optimiser."""

    lbfgs = "lbfgs"
    minimize = "minimize"  # pilco-matlab's minimize.m: BFGS, iterations = line searches
    adam = "adam"


@dataclass
class SearchReport:
    """What a policy search did (filled in by :func:`optimise_policy` and
    :func:`optimise_with_restarts` when given one; the profile's search table).

    Attributes:
        policies: searches run (the starting policy and every fresh one of a restart).
        restarts: times the fresh policies were called in (a search that ended on the plateau, or
            whose start could not be rolled out).
        rounds: optimiser histories started (L-BFGS rounds; one per search for ``minimize``/Adam).
        iterations: optimiser iterations (L-BFGS and ``minimize``: line searches; Adam: steps).
        evaluations: rollouts with their gradient, rejected trial points included.
        seconds: wall time.
    """

    policies: int = 0
    restarts: int = 0
    rounds: int = 0
    iterations: int = 0
    evaluations: int = 0
    seconds: float = 0.0

    def add(self, other: SearchReport) -> None:
        """Add ``other``'s counts (a search run beside this one) to these; ``seconds`` stays."""
        self.policies += other.policies
        self.restarts += other.restarts
        self.rounds += other.rounds
        self.iterations += other.iterations
        self.evaluations += other.evaluations


def expected_return(policy, gp: PredictiveTerms, spec: TaskSpec, horizon: int, compile: bool = False) -> torch.Tensor:
    """``V = Σ_{t=1..H} E[R(s_t)]``, averaged over a batch of start distributions (a scalar).

    ``compile``: :func:`~fleet_rl.pilco.rollout.rollout`'s compiled steps.
    """
    rewards, _, _ = rollout(policy, gp, spec, horizon, compile=compile)
    return rewards.sum(-1).mean()


def optimise_policy(
    policy,
    gp: PredictiveTerms,
    spec: TaskSpec,
    horizon: int,
    iterations: int = 75,
    method: str = "lbfgs",
    lr: float = 0.01,
    progress: bool | None = None,
    lbfgs_lr: float = 0.1,
    unit_steps: bool = False,
    compile: bool = False,
    device: torch.device | str | None = None,
    report: SearchReport | None = None,
) -> float:
    """Maximise the expected return of ``policy`` in place through the GP ``gp``.

    Args:
        policy: the :class:`~fleet_rl.pilco.policy.RBFPolicy` to optimise.
        gp: predictive terms of the agent whose process the policy is optimised through.
        spec: the task; horizon: planning horizon ``H``.
        iterations: L-BFGS iteration cap over all rounds (PILCO: 75 pendulum, 150 cart-pole),
            ``minimize`` line searches, or Adam steps. A round (one L-BFGS history) may evaluate
            the rollout at most 1.5 times as often as the iterations it has left; a round that
            ends on that limit, or on a failed line search, is followed by a fresh round from the
            best point, so one search can evaluate about twice as often as ``iterations`` in all.
            The search stops after a round that did not improve on its start (a fresh round from
            the same point would repeat it).
        method: ``"lbfgs"`` (strong-Wolfe line search), ``"minimize"`` (below) or ``"adam"``.
        progress: show a progress bar (default: only when stderr is a terminal).
        lbfgs_lr: L-BFGS's initial step scale. torch's first step of a round is
            ``lr * min(1, 1/|g|_1) * (-g)``: of length at most ``lr`` for a large gradient, and
            ``lr |g|`` once ``|g|_1 < 1``. Far from the target the saturating reward is flat, and a
            unit first step can land on a plateau of zero gradient (pilco-matlab's ``minimize``
            starts with a step proportional to the gradient). The strong-Wolfe search extrapolates
            from it; on a plateau, though, the step can be so short that rounding noise in the
            rollout's value (about 1e-7 relative on fitted GPs) hides its decrease, and the round
            fails. A fresh round from the same best point would repeat it exactly, so the search
            stops there.
        unit_steps: scale only each round's first (steepest-descent) step by ``lbfgs_lr`` and start
            the later line searches at the full quasi-Newton step, as L-BFGS is designed to. With
            ``False`` (the default) every line search starts at ``lbfgs_lr`` times the step, so
            each iteration costs at least two rollouts and a round ends on its evaluation limit
            sooner.

    ``compile=True`` evaluates the rollouts with :func:`torch.compile` d steps (the rollout's
    ``compile``): the same formulas at a fraction of the cost per step, after a one-off
    compilation per process (``docs/benchmarks.md``). The rollouts agree with the eager ones to rounding (see
    :func:`~fleet_rl.pilco.rollout.rollout`), which the search amplifies: from a plateau of the
    saturating reward the two can end in different optima.

    ``device`` (e.g. ``"cuda"``) runs the rollouts there, batched as on the CPU
    (:class:`~fleet_rl.pilco.lockstep.Request`); the policy, its optimiser and the returned value
    stay on the CPU. Default: the device of the policy and terms.

    ``method="minimize"`` is pilco-matlab's ``minimize.m`` (:mod:`fleet_rl.pilco.minimize`): BFGS
    with at most ``iterations`` line searches of at most 30 rollouts each, its first trial step at
    most unit length in parameter space; ``lr``, ``lbfgs_lr`` and ``unit_steps`` do not apply.

    ``report``: a :class:`SearchReport` that the search adds its counts to.

    Returns:
        the best expected return found; the policy is left at the best parameters.
    """
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    method = one_of(method, Method, "method")
    params = [p for p in policy.parameters() if p.requires_grad]
    best = {
        "value": -float("inf"),
        "evaluated": 0,
        "state": {k: v.detach().clone() for k, v in policy.state_dict().items()},
    }
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=None, desc="policy search", leave=False, disable=not show)

    opt = None  # the torch optimiser (none for "minimize")
    report = SearchReport() if report is None else report
    report.policies += 1

    def closure():
        report.evaluations += 1
        try:
            # inside fleet_rl.pilco.lockstep.lockstep_map, batched with the other problems' rollouts
            value, grads = evaluate_returns(Request(policy, gp, spec, horizon, compile=compile, device=device))
            for p, g in zip(params, grads, strict=True):
                p.grad = g
        except MomentMatchingError:  # a RolloutError, or the policy's own (pseudo-input) Cholesky
            if best["evaluated"] == 0:
                raise  # the starting point itself is broken: say so instead of optimising
            # a line-search trial step left the region where the rollout (or its gradient) is finite,
            # or where the pseudo-form policy's kernel matrix is positive definite
            if opt is None:
                raise EvaluationFailed from None  # minimize halves the step
            return reject_trial_point(opt)
        best["evaluated"] += 1
        if value.item() > best["value"]:
            best["value"] = value.item()
            best["state"] = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        bar.set_postfix(V=f"{best['value']:.3f}")
        bar.update(1)
        return -value

    try:
        if iterations == 0:
            best["value"] = evaluate_returns(Request(policy, gp, spec, horizon, grad=False, device=device))[0].item()
        elif method == "lbfgs":
            # like pilco-matlab's minimize: when a line search fails, restart from the best point
            # with a fresh (steepest-descent) history. A round that did not improve on its start
            # failed at its first (steepest-descent) line search, and a fresh round from that same
            # point would repeat it exactly (the rollouts are deterministic): stop after one.
            remaining = iterations
            while remaining > 0:
                before, budget = best["value"], int(remaining * 1.5) + 1
                opt = torch.optim.LBFGS(
                    params,
                    lr=lbfgs_lr,
                    max_iter=1 if unit_steps else remaining,
                    max_eval=budget,
                    line_search_fn="strong_wolfe",
                    history_size=50,
                    tolerance_grad=1e-300,  # the saturating reward has tiny gradients far from the target
                    tolerance_change=1e-300,
                )
                report.rounds += 1
                opt.step(closure)
                done = opt.state[params[0]].get("n_iter", 1)
                if unit_steps and remaining > 1:
                    # the first (steepest-descent) step was scaled by lbfgs_lr; quasi-Newton steps
                    # start their line search at the full step, as L-BFGS is meant to
                    group = opt.param_groups[0]
                    group["lr"], group["max_iter"] = 1.0, remaining - 1
                    group["max_eval"] = budget - opt.state[params[0]]["func_evals"]
                    if group["max_eval"] > 1:
                        opt.step(closure)
                    done = opt.state[params[0]].get("n_iter", 1)
                remaining -= max(1, done)
                report.iterations += done
                policy.load_state_dict(best["state"])
                if best["value"] <= before:
                    break
        elif method == "minimize":
            report.rounds += 1
            _run_minimize(params, closure, iterations, report)
        elif method == "adam":
            report.rounds += 1
            report.iterations += iterations
            opt = torch.optim.Adam(params, lr=lr)
            for _ in range(iterations):
                opt.step(closure)
        else:  # pragma: no cover (one_of above)
            raise AssertionError(method)
    finally:
        bar.close()
    policy.load_state_dict(best["state"])
    return best["value"]


def _run_minimize(params: list[torch.Tensor], closure, line_searches: int, report: SearchReport) -> None:
    """:func:`~fleet_rl.pilco.minimize.bfgs_minimize` of ``closure``'s ``-V`` over the flattened ``params``."""

    def fun(x: torch.Tensor):
        with torch.no_grad():
            vector_to_parameters(x, params)
        loss = closure()  # raises EvaluationFailed where the rollout or the policy's Cholesky fails
        return float(loss.detach()), torch.cat([p.grad.reshape(-1) for p in params]).clone()

    def counted() -> None:
        report.iterations += 1

    bfgs_minimize(fun, parameters_to_vector(params).detach().clone(), line_searches, on_line_search=counted)


def optimise_with_restarts(
    policy,
    gp: PredictiveTerms,
    spec: TaskSpec,
    horizon: int,
    new_policy: Callable[[], torch.nn.Module],
    restarts: int = 0,
    plateau: float = 0.01,
    report: SearchReport | None = None,
    **search,
) -> float:
    """:func:`optimise_policy`, then fresh policies while the best expected return is on a plateau.

    Far from the target the saturating reward is flat and its gradient vanishes, so a search can end
    where it started. When the best expected return is below ``plateau``, ``restarts`` policies from
    ``new_policy()`` are optimised as well, side by side in lockstep (their rollouts batched, each
    search with its own optimiser state); the best one is loaded into ``policy``.

    A starting point that cannot be rolled out at all (a :class:`MomentMatchingError` at the search's
    first evaluation: e.g. the previous episode's policy drives the state where the new GP's moments
    are not a valid Gaussian) counts as one more stuck search: the fresh policies take over, and the
    error is raised, with the number of policies tried, only when every one of them fails so.
    With ``restarts=0`` it is raised at once. The fallback draws random numbers only when a
    start fails, so runs that never meet such a start are as without it.

    Args:
        new_policy: builds a freshly initialised policy (it draws from the caller's seeded generator).
        restarts: the fresh policies tried from a plateau (0: plain :func:`optimise_policy`).
        plateau: the expected return below which the search counts as stuck.
        report: a :class:`SearchReport` that every search adds its counts to.
        **search: passed to :func:`optimise_policy` (``iterations``, ``method``, ``lr``, ``progress``,
            ``compile``, ...).

    Returns:
        the best expected return found.
    """
    if restarts < 0:
        raise ValueError(f"restarts must be >= 0, got {restarts}")
    t0 = time.perf_counter()
    report = SearchReport() if report is None else report

    def search_from(candidate, what: str, counts: SearchReport) -> tuple[float, MomentMatchingError | None]:
        """The candidate's best value, or ``-inf`` and the error where its start cannot be rolled out
        (its counts go to ``counts``: one report per thread of the lockstep)."""
        try:
            return optimise_policy(candidate, gp, spec, horizon, report=counts, **search), None
        except MomentMatchingError as err:
            if restarts == 0:
                raise
            log.warning("%s cannot be rolled out (%s)", what, err)
            return -float("inf"), err

    best, failure = search_from(policy, "the search's starting policy", report)
    tried = 1
    if restarts and best < plateau:
        # every fresh policy is drawn first (in order), then all are searched side by side, their
        # rollouts batched (lockstep_map); the best is kept (the first of equals)
        report.restarts += 1
        candidates = [new_policy() for _ in range(restarts)]
        counts = [SearchReport() for _ in candidates]
        outcomes = lockstep_map(
            lambda i: search_from(candidates[i], "a fresh policy", counts[i]), range(len(candidates))
        )
        for c in counts:
            report.add(c)
        tried += len(candidates)
        for candidate, (value, err) in zip(candidates, outcomes, strict=True):
            failure = err or failure
            if value > best:
                policy.load_state_dict(candidate.state_dict())
                best = value
    report.seconds += time.perf_counter() - t0
    if best == -float("inf"):
        raise type(failure)(f"none of the {tried} policies tried could be rolled out; the last: {failure}") from failure
    return best
