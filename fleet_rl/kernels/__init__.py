"""Kernels: the spherical coregionalisation kernel over agent indices."""

from fleet_rl.kernels.spherical_coregion import (
    SphericalCoregionalizationKernel,
    check_correlation,
    spherical_angles,
    spherical_cholesky,
)

__all__ = ["SphericalCoregionalizationKernel", "check_correlation", "spherical_angles", "spherical_cholesky"]
