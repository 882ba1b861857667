"""Kernels: the spherical coregionalisation kernel over agent indices."""

from fleet_rl.kernels.spherical_coregion import (
    SphericalCoregionalizationKernel,
    spherical_angles,
    spherical_cholesky,
)

__all__ = ["SphericalCoregionalizationKernel", "spherical_angles", "spherical_cholesky"]
