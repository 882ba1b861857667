"""Dynamics models: the dependent GP and its moment matching."""

from fleet_rl.models.dependent_gp import Coupling, DependentGP, Posterior
from fleet_rl.models.exact_mll import CholeskyError
from fleet_rl.models.fit import FitReport
from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms, moment_match, stack_terms

__all__ = [
    "Coupling",
    "DependentGP",
    "Posterior",
    "FitReport",
    "PredictiveTerms",
    "moment_match",
    "stack_terms",
    "CholeskyError",
    "MomentMatchingError",
]
