"""The exceptions fleet_rl raises for things other than a bad argument value.

:class:`FleetRLError` is the base of all of them:

* :class:`ConfigError` (also a ``ValueError``): an experiment's configuration cannot be run (an
  unknown key, a value out of range, agent indices that do not exist), found before any compute;
* :class:`RunDirectoryError`: a run directory or cache entry cannot be used as asked (another
  process holds it, it holds another configuration's run, its checkpoint is unreadable);
* :class:`NumericalError` (also a ``FloatingPointError``): a computation whose result is not finite
  or not valid; :class:`~fleet_rl.models.exact_mll.CholeskyError` (a kernel matrix that stays
  indefinite after the bounded jitter) and :class:`~fleet_rl.models.moments.MomentMatchingError`
  (with :class:`~fleet_rl.pilco.rollout.RolloutError`) are its subclasses;
* :class:`RunFailedError` (also a ``RuntimeError``): a run that a driver (``fleet-rl reproduce``,
  ``fleet-rl fleet``) started exited with an error; its log is named;
* :class:`WriteError` (also an ``OSError``): a result or checkpoint file cannot be written (a full
  disk); the files written before it are intact, and the same command continues the run.

Bad argument values of the library's functions and classes (a negative mass, a wrong shape) stay
``ValueError``, as in the Python standard library.
"""

from __future__ import annotations

__all__ = ["FleetRLError", "ConfigError", "RunDirectoryError", "NumericalError", "RunFailedError", "WriteError"]


class FleetRLError(Exception):
    """Base class of fleet_rl's exceptions."""


class ConfigError(FleetRLError, ValueError):
    """An experiment's configuration cannot be run; raised before any compute."""


class RunDirectoryError(FleetRLError):
    """A run directory or pre-training cache entry cannot be used as asked."""


class NumericalError(FleetRLError, FloatingPointError):
    """A result that is not finite or not valid (an indefinite matrix, a NaN moment)."""


class RunFailedError(FleetRLError, RuntimeError):
    """A run that a driver started as a subprocess exited with an error."""


class WriteError(FleetRLError, OSError):
    """A file cannot be written (a full disk or quota); what was written before is intact."""
