"""pilco-matlab's BFGS (minimize.m) as fleet_rl.pilco.minimize reimplements it."""

import math

import pytest
import torch

from fleet_rl.errors import NumericalError
from fleet_rl.pilco.minimize import EvaluationFailed, _cubic_minimiser, bfgs_minimize


def _rosenbrock(x):
    x = x.detach().clone().requires_grad_(True)
    f = (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2
    f.backward()
    return f.item(), x.grad


def test_bfgs_finds_the_rosenbrock_minimum_and_never_accepts_a_worse_point():
    seen = []

    def fun(x):
        f, g = _rosenbrock(x)
        seen.append((x.clone(), f))
        return f, g

    x, f = bfgs_minimize(fun, torch.tensor([-1.2, 1.0], dtype=torch.float64), line_searches=100)
    torch.testing.assert_close(x, torch.tensor([1.0, 1.0], dtype=torch.float64), rtol=0, atol=1e-8)
    assert f < 1e-14 and len(seen) < 200
    assert f == min(v for _, v in seen)


def test_bfgs_solves_a_quadratic_in_about_its_dimension_of_line_searches():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(8, 8, generator=g, dtype=torch.float64)
    a = a @ a.T + torch.eye(8, dtype=torch.float64)
    _, f = bfgs_minimize(lambda x: (float(0.5 * x @ a @ x), a @ x), torch.ones(8, dtype=torch.float64), 16)
    assert f < 1e-12


def test_first_trial_step_is_at_most_unit_length_and_the_budget_counts_line_searches():
    x0 = torch.zeros(3, dtype=torch.float64)
    trials = []

    def steep(x):  # a linear function: every line search extrapolates until its evaluation budget
        trials.append(x.clone())
        return float(-100.0 * x.sum()), torch.full((3,), -100.0, dtype=torch.float64)

    bfgs_minimize(steep, x0, line_searches=1, max_evals=4)
    assert len(trials) == 1 + 4  # the start, then one line search of at most 4 evaluations
    assert float(trials[1].norm()) <= 1.0 + 1e-12
    assert all(float(b.norm()) > float(a.norm()) for a, b in zip(trials[1:-1], trials[2:], strict=True))


def test_failed_evaluations_halve_the_step_and_a_broken_start_raises():
    def walled(x):  # undefined beyond x = 0.5
        if x[0] > 0.5:
            raise EvaluationFailed
        return _rosenbrock(x)

    x, f = bfgs_minimize(walled, torch.tensor([-1.2, 1.0], dtype=torch.float64), 100)
    assert x[0] <= 0.5 and f < 0.27  # the constrained minimum is 0.25 at (0.5, 0.25)
    with pytest.raises(NumericalError, match="not finite"):
        bfgs_minimize(lambda x: (float("nan"), x), torch.zeros(2, dtype=torch.float64), 5)


@pytest.mark.parametrize("extrapolating", [True, False])
def test_cubic_step_is_the_minimum_of_the_cubic_fit_within_its_range(extrapolating):
    # f(a) = a^3 / 3 - 2 a: slope a^2 - 2, minimum at sqrt(2)
    f = lambda a: a**3 / 3 - 2 * a  # noqa: E731
    s = lambda a: a**2 - 2  # noqa: E731
    x = 1.0 if extrapolating else 2.0
    z = _cubic_minimiser(x, f(x) - f(0.0), s(0.0), s(x), extrapolating)
    assert z == pytest.approx(math.sqrt(2))
    assert _cubic_minimiser(1.0, 0.0, -1.0, -1.0, True) == 5.0  # a line: the longest extrapolation


def test_line_search_that_runs_out_on_failures_keeps_the_better_bracket_end():
    """minimize.m ends such a search on the better of its bracket's ends, not on its start."""
    from fleet_rl.pilco.minimize import _LineSearch

    def fun(x):  # (x - 1)^2, undefined on 0 < x < 1.7
        if 0 < float(x) < 1.7:
            raise EvaluationFailed
        return float((x - 1) ** 2), 2 * (x - 1)

    x0 = torch.zeros(1, dtype=torch.float64)
    f0, g0 = fun(x0)
    point, ok = _LineSearch(fun, x0, f0, g0, -g0, max_evals=6).run(0.9)  # first trial at x = 1.8
    assert not ok and point.a == 0.9 and point.f == pytest.approx(0.64)
