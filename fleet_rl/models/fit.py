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

import torch

from fleet_rl._checks import finite_grads, reject_trial_point
from fleet_rl.errors import NumericalError
from fleet_rl.models.exact_mll import CholeskyError

__all__ = ["fit_marginal_likelihood"]


def fit_marginal_likelihood(model, iterations: int):
    """Maximise ``model``'s penalised exact marginal likelihood with at most ``iterations`` L-BFGS
    iterations, in place, leaving it at the best point seen; returns ``model``.

    Raises:
        NumericalError (a FloatingPointError), CholeskyError: the likelihood or its gradient is not finite at the
            starting point itself.
    """
    gp = model._require_data()
    params = [p for p in gp.parameters() if p.requires_grad]
    n = model.train_inputs.shape[0]
    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe")
    best = {"loss": math.inf, "state": None}

    def closure():
        opt.zero_grad()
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
    return model
