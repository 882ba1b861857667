"""Fitting a :class:`~fleet_rl.models.DependentGP`: maximise its exact marginal likelihood.

As BoTorch fits its models outside them (``botorch.fit``), the fit lives here: L-BFGS with a
strong-Wolfe line search on the penalised negative log marginal likelihood per sample,

.. math::

    \\mathcal{L}(\\theta) = \\frac{1}{n} \\left( -\\log p(y \\mid X, \\theta) + \\mathrm{penalty}(\\theta) \\right),

over every free hyperparameter (lengthscales, signal and noise variances, and the spherical angles
of ``C`` for the ``dependent`` coupling), in float64. The penalty is PILCO's curb on extreme
signal-to-noise ratios and lengthscales (:meth:`~fleet_rl.models.DependentGP.penalty`). A
line-search trial point where the likelihood is not finite (an overflowing lengthscale, a kernel
matrix that stays indefinite) is rejected, not fed to the optimiser; the best point seen is kept.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011 (the hyperparameter penalty, pilco-matlab's ``hypCurb``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from fleet_rl._checks import finite_grads, reject_trial_point
from fleet_rl.errors import NumericalError
from fleet_rl.models.exact_mll import CholeskyError

__all__ = ["FitReport", "fit_marginal_likelihood"]


@dataclass
class FitReport:
    """What one marginal-likelihood fit did (``DependentGP.last_fit``; the profile's fit table).

    Attributes:
        n: training samples the likelihood was evaluated on (``fit_subset``'s, if set).
        start: ``"data"`` (initial values from the data), ``"warm"`` (a previous fit's
            hyperparameters) or ``"fallback"`` (a warm start that was not finite; then from the data).
        iterations: L-BFGS iterations taken; evaluations: likelihood-and-gradient evaluations.
        loss: the best penalised negative log marginal likelihood per sample.
        seconds: wall time of the fit.
    """

    n: int
    start: str
    iterations: int = 0
    evaluations: int = 0
    loss: float = math.nan
    seconds: float = 0.0


def fit_marginal_likelihood(model, iterations: int, tolerance_change: float = 1e-9, start: str = "data") -> FitReport:
    """Maximise ``model``'s penalised exact marginal likelihood with at most ``iterations`` L-BFGS
    iterations, in place, leaving it at the best point seen.

    Args:
        model: a :class:`~fleet_rl.models.DependentGP` with data, at its starting hyperparameters.
        iterations: the L-BFGS iteration cap.
        tolerance_change: stop once an iteration changes the per-sample loss (or the parameters) by
            less than this (torch's L-BFGS ``tolerance_change``).
        start: where the starting point came from (recorded in the report).

    Returns:
        the :class:`FitReport`.

    Raises:
        NumericalError (a FloatingPointError), CholeskyError: the likelihood or its gradient is not finite at the
            starting point itself.
    """
    gp = model._require_data()
    params = [p for p in gp.parameters() if p.requires_grad]
    n = model.train_inputs.shape[0]
    t0 = time.perf_counter()
    report = FitReport(n=int(n), start=start)
    opt = torch.optim.LBFGS(
        params, lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe", tolerance_change=tolerance_change
    )
    best = {"loss": math.inf, "state": None}

    def closure():
        opt.zero_grad()
        report.evaluations += 1
        try:
            loss = (-model.marginal_log_likelihood() + model.penalty()) / n
            if not torch.isfinite(loss):
                raise NumericalError("marginal likelihood became non-finite during the fit")
            loss.backward()
            if not finite_grads(params):
                raise NumericalError("non-finite marginal-likelihood gradient during the fit")
        except (FloatingPointError, CholeskyError):
            if best["state"] is None:
                raise  # the starting point itself is broken: say so
            # a line-search trial point left the region where the likelihood is defined (e.g. an
            # overflowing lengthscale)
            return reject_trial_point(opt)
        if loss.item() < best["loss"]:
            best["loss"] = loss.item()
            best["state"] = {k: v.detach().clone() for k, v in gp.state_dict().items()}
        return loss

    opt.step(closure)
    if best["state"] is not None:
        gp.load_state_dict(best["state"])
    report.iterations = int(opt.state[params[0]].get("n_iter", 0))
    report.loss = best["loss"]
    report.seconds = time.perf_counter() - t0
    return report
