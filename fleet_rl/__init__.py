"""fleet_rl: fleet reinforcement learning with dependent Gaussian processes and PILCO.

Importing the package registers the gymnasium environments ``fleet_rl/PendulumSwingUp-v0``
and ``fleet_rl/CartPoleSwingUp-v0``, and asks MKL for alignment-independent results
(:mod:`fleet_rl._blas`), on which lockstep batching's bit-for-bit promise rests.
"""

from fleet_rl._blas import request_strict_blas

request_strict_blas()

import fleet_rl.envs  # noqa: E402, F401  (registers the gymnasium environments)
from fleet_rl.envs import CartPoleSwingUpEnv, PendulumSwingUpEnv, make_fleet  # noqa: E402
from fleet_rl.errors import (  # noqa: E402
    ConfigError,
    FleetRLError,
    NumericalError,
    RunDirectoryError,
    RunFailedError,
    WriteError,
)
from fleet_rl.kernels import SphericalCoregionalizationKernel  # noqa: E402
from fleet_rl.models import Coupling, DependentGP  # noqa: E402
from fleet_rl.pilco import RBFPolicy, TaskSpec  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "CartPoleSwingUpEnv",
    "ConfigError",
    "Coupling",
    "DependentGP",
    "FleetRLError",
    "NumericalError",
    "PendulumSwingUpEnv",
    "RBFPolicy",
    "RunDirectoryError",
    "RunFailedError",
    "SphericalCoregionalizationKernel",
    "TaskSpec",
    "WriteError",
    "__version__",
    "make_fleet",
]
