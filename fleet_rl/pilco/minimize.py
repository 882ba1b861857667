"""BFGS with a Wolfe–Powell line search, as pilco-matlab's policy search runs it.

pilco-matlab optimises the policy with C. E. Rasmussen's ``minimize.m``, which for fewer than 1000
parameters is a full BFGS method. Its particulars, reimplemented here (not translated), are what
distinguish it from ``torch.optim.LBFGS``:

* the budget counts line searches (``opt.length``: 75 pendulum, 150 cart-pole), each with at most
  ``max_evals`` function evaluations (``opt.MFEPLS = 30``);
* every line search starts with a trial step of at most unit length in parameter space
  (``‖b r‖ <= 1``), otherwise at the step accepted by the previous line search;
* the line search accepts a point when ``f(a) <= f(0)`` (no sufficient-decrease slope, ``ρ = 0``)
  and ``|f'(a)| <= σ |f'(0)|`` with ``σ = 0.5``; it extrapolates by cubic fits (at most 5× the
  last step, at least 1.1×) while the slope is still steep, and then interpolates by cubic fits
  inside the bracket (at least 10% away from its ends);
* an evaluation that fails (a non-finite value, or an error the caller names) halves the step
  towards the last good point and tries again;
* a failed line search is tolerated once; two in a row end the search.

Two guards against rounding that ``minimize.m`` does without: a direction that is not downhill
restarts from steepest descent, and an update with ``tᵀy <= 0`` is skipped (under the line
search's conditions ``tᵀy > 0`` holds in exact arithmetic).

References:
    C. E. Rasmussen. minimize.m (2011), distributed with pilco-matlab (``util/minimize.m``).
    J. Nocedal and S. J. Wright. Numerical Optimization, 2nd ed., 2006, §3.5 and §6.1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from fleet_rl.errors import NumericalError

__all__ = ["bfgs_minimize", "EvaluationFailed"]

SIGMA = 0.5  # curvature condition |f'(a)| <= SIGMA |f'(0)|
EXTRAPOLATE_MAX = 5.0  # an extrapolated step is at most this many times the last one
INTERPOLATE_MARGIN = 0.1  # interpolated points stay this fraction away from the bracket's ends


class EvaluationFailed(Exception):
    """Raised by an objective at a point where it cannot be evaluated (the step is then halved)."""


@dataclass
class _Point:
    """A point ``a`` on the search line with value ``f``, gradient ``g`` and slope ``s = g·d``."""

    a: float
    f: float
    g: torch.Tensor | None
    s: float

    @property
    def finite(self) -> bool:
        return math.isfinite(self.f) and math.isfinite(self.s)


def _cubic_minimiser(x: float, df: float, s0: float, s1: float, extrapolating: bool) -> float:
    """Step to the minimum of the cubic with value 0 and slope ``s0`` at 0, ``df`` and ``s1`` at ``x``,
    kept in the allowed range (extrapolation: ``[1.1 x, 5 x]``; interpolation: ``[0.1 x, 0.9 x]``)."""
    a = -6.0 * df + 3.0 * (s0 + s1) * x
    b = 3.0 * df - (2.0 * s0 + s1) * x
    disc = b * b - a * s0 * x
    z = float("nan")
    if disc >= 0 and b + math.sqrt(disc) != 0:
        z = -s0 * x * x / (b + math.sqrt(disc))
    if extrapolating:
        if not math.isfinite(z) or z < x or z > EXTRAPOLATE_MAX * x:
            z = EXTRAPOLATE_MAX * x
        return max(z, (1.0 + INTERPOLATE_MARGIN) * x)
    if not math.isfinite(z) or z < 0 or z > x:
        z = x / 2
    return min(max(z, INTERPOLATE_MARGIN * x), (1.0 - INTERPOLATE_MARGIN) * x)


class _LineSearch:
    """One Wolfe–Powell line search along ``d`` from ``x0`` (value ``f0``, slope ``s0 < 0``)."""

    def __init__(self, fun, x0: torch.Tensor, f0: float, g0: torch.Tensor, d: torch.Tensor, max_evals: int):
        self.fun, self.x0, self.d, self.max_evals = fun, x0, d, max_evals
        self.start = _Point(0.0, f0, g0, float(g0 @ d))
        self.evals = 0

    def _condition(self, p: _Point) -> int:
        """-2: value above f(0); 0: slope still steep; 1: slope steep upwards; 2: Wolfe–Powell holds."""
        if p.f > self.start.f:
            return -2
        c = -SIGMA * self.start.s
        if p.s < -c:
            return 0
        return 1 if p.s > c else 2

    def _evaluate(self, a: float, towards: float) -> _Point:
        """Evaluate at step ``a``; on failure halve the distance to ``towards`` and retry (within budget)."""
        while self.evals < self.max_evals:
            self.evals += 1
            try:
                f, g = self.fun(self.x0 + a * self.d)
                s = float(g @ self.d)
                if math.isfinite(f) and math.isfinite(s):
                    return _Point(a, f, g, s)
            except EvaluationFailed:
                pass
            a = (towards + a) / 2
        return _Point(a, float("nan"), None, float("nan"))

    def run(self, step: float) -> tuple[_Point, bool]:
        """``(the point reached, whether it satisfies the Wolfe–Powell conditions)``."""
        p0 = p1 = self.start
        p3 = self._evaluate(step, p1.a)
        # extrapolate while the value is fine and the slope still steep
        while p3.finite and self._condition(p3) == 0 and self.evals < self.max_evals:
            p0, p1 = p1, p3
            a = p0.a + _cubic_minimiser(p1.a - p0.a, p1.f - p0.f, p0.s, p1.s, extrapolating=True)
            p3 = self._evaluate(a, p1.a)
        # interpolate inside the bracket [p1, p3]
        while True:
            if not p3.finite:
                p2 = p1
                break
            p2 = p3 if p1.f > p3.f else p1
            if self._condition(p2) > 1 or self.evals >= self.max_evals:
                break
            a = p1.a + _cubic_minimiser(p3.a - p1.a, p3.f - p1.f, p1.s, p3.s, extrapolating=False)
            p2 = self._evaluate(a, p1.a)
            if not p2.finite:  # the budget ran out on failures: the loop ends on the better of p1, p3
                p2 = p1
            cond = self._condition(p2)
            if (cond > -1 and p2.s > 0) or cond < -1:
                p3 = p2
            else:
                p1 = p2
        return p2, self._condition(p2) == 2


def bfgs_minimize(
    fun: Callable[[torch.Tensor], tuple[float, torch.Tensor]],
    x0: torch.Tensor,
    line_searches: int,
    max_evals: int = 30,
    on_line_search: Callable[[], None] | None = None,
) -> tuple[torch.Tensor, float]:
    """Minimise ``fun`` from ``x0`` by BFGS with ``minimize.m``'s line search (module docstring).

    Args:
        fun: ``x [P] -> (f, grad [P])``; may raise :class:`EvaluationFailed` (or return a
            non-finite value) where it cannot be evaluated.
        x0: ``[P]`` float64 start; ``fun`` must be finite there.
        line_searches: the budget (pilco-matlab's ``opt.length``).
        max_evals: evaluations per line search (``opt.MFEPLS``).
        on_line_search: called at the start of every line search (to count them).

    Returns:
        ``(x [P], f)``: where the last line search ended (``f <= f(x0)``; after a failed line
        search that point need not satisfy the Wolfe–Powell conditions, as in ``minimize.m``).

    Raises:
        NumericalError: ``fun`` or its gradient is not finite at ``x0``.
    """
    f, g = fun(x0)
    if not (math.isfinite(f) and bool(torch.isfinite(g).all())):
        raise NumericalError("the objective is not finite at the starting point")
    x = x0.clone()
    h = torch.eye(x.numel(), dtype=x.dtype)
    r = -g
    slope = float(r @ g)
    step = -1.0 / (slope - 1.0)  # a first step of length |g| / (1 + |g|^2)
    failed_last = False
    for _ in range(line_searches):
        if slope >= 0:  # not a descent direction (only by rounding): restart from steepest descent
            h = torch.eye(x.numel(), dtype=x.dtype)
            r = -g
            slope = float(r @ g)
        norm = float(r.norm())
        if norm == 0:
            break
        step = max(min(step, 1.0 / norm), 1e-7 / norm)
        if on_line_search is not None:
            on_line_search()
        point, ok = _LineSearch(fun, x, f, g, r, max_evals).run(step)  # a finite point, f <= f(x)
        if ok:
            t, y = point.a * r, point.g - g
            ty = float(t @ y)  # > 0 under the curvature condition
            if ty > 0:
                hy = h @ y
                h = (
                    h
                    + ((ty + float(y @ hy)) / ty**2) * torch.outer(t, t)
                    - (torch.outer(hy, t) + torch.outer(t, hy)) / ty
                )
        x, f, g = x + point.a * r, point.f, point.g
        step = point.a
        if not ok and failed_last:
            break
        failed_last = not ok
        r = -(h @ g)
        slope = float(r @ g)
    return x, f
