"""fleet_rl: fleet reinforcement learning with dependent Gaussian processes and PILCO.

Importing the package registers the gymnasium environments ``fleet_rl/PendulumSwingUp-v0``
and ``fleet_rl/CartPoleSwingUp-v0``.
"""

import fleet_rl.envs  # noqa: F401  (registers the gymnasium environments)
from fleet_rl.kernels import SphericalCoregionalizationKernel
from fleet_rl.models import DependentGP

__version__ = "0.1.0"
__all__ = ["DependentGP", "SphericalCoregionalizationKernel", "__version__"]
