"""Dynamics models: the dependent GP and its moment matching."""

from fleet_rl.models.dependent_gp import DependentGP, Posterior

__all__ = ["DependentGP", "Posterior"]
