"""Coregionalisation kernel whose task matrix is a correlation matrix in spherical coordinates.

References:
    J. C. Pinheiro and D. M. Bates. Unconstrained parametrizations for variance-covariance
    matrices. Statistics and Computing, 6:289-296, 1996.
    E. V. Bonilla, K. M. A. Chai and C. K. I. Williams. Multi-task Gaussian process
    prediction. NeurIPS 20, 2008.
"""

from __future__ import annotations

import math

import torch
from gpytorch.constraints import Interval
from gpytorch.kernels import Kernel

from fleet_rl._checks import brief, flag, integer

__all__ = ["SphericalCoregionalizationKernel", "check_correlation", "spherical_cholesky", "spherical_angles"]


def spherical_cholesky(angles: torch.Tensor, num_tasks: int) -> torch.Tensor:
    r"""Lower-triangular factor with unit-length rows from spherical angles.

    Args:
        angles: ``[*batch, n(n-1)/2]`` angles :math:`\psi \in (0, \pi)`, row-major over the
            strictly lower triangle (row 1 has one angle, row 2 two, ...).
        num_tasks: n.

    Returns:
        ``[*batch, n, n]`` lower-triangular ``L`` with ``L @ L.mT`` a correlation matrix.
    """
    batch = angles.shape[:-1]
    first = torch.zeros(*batch, num_tasks, dtype=angles.dtype, device=angles.device)
    first[..., 0] = 1.0
    rows = [first]
    start = 0
    for r in range(1, num_tasks):
        psi = angles[..., start : start + r]  # [*batch, r]
        start += r
        cos, sin = torch.cos(psi), torch.sin(psi)
        # running products of sines: prefix[k] = prod_{l<k} sin psi_l, k = 0..r
        ones = torch.ones(*batch, 1, dtype=angles.dtype, device=angles.device)
        prefix = torch.cumprod(torch.cat([ones, sin], dim=-1), dim=-1)  # [*batch, r+1]
        entries = torch.cat([prefix[..., :r] * cos, prefix[..., r:]], dim=-1)  # [*batch, r+1]
        pad = torch.zeros(*batch, num_tasks - r - 1, dtype=angles.dtype, device=angles.device)
        rows.append(torch.cat([entries, pad], dim=-1))
    return torch.stack(rows, dim=-2)


def spherical_angles(corr: torch.Tensor) -> torch.Tensor:
    r"""Inverse of :func:`spherical_cholesky`: angles of a positive-definite correlation matrix.

    Args:
        corr: ``[*batch, n, n]`` symmetric, unit-diagonal, positive-definite matrix.

    Returns:
        ``[*batch, n(n-1)/2]`` angles in :math:`(0, \pi)`.
    """
    n = corr.shape[-1]
    chol = torch.linalg.cholesky(corr)
    angles = []
    for r in range(1, n):
        remaining = torch.ones_like(chol[..., r, 0])  # prod of sines so far
        for k in range(r):
            cos = (chol[..., r, k] / remaining).clamp(-1.0, 1.0)
            psi = torch.arccos(cos)
            angles.append(psi)
            remaining = remaining * torch.sin(psi)
    if not angles:
        return corr.new_zeros(*corr.shape[:-2], 0)
    return torch.stack(angles, dim=-1)


def check_correlation(corr, n: int, name: str = "correlation") -> torch.Tensor:
    """``corr`` as a float64 tensor, checked to be ``[..., n, n]`` correlation matrices.

    Raises:
        ValueError: (one line) a wrong shape, NaN or inf, an asymmetric matrix, a diagonal other
            than ones, or a matrix that is not positive definite.
    """
    try:
        corr = torch.as_tensor(corr, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"{name} must be a [..., {n}, {n}] tensor, got {brief(corr)}") from None
    if corr.dim() < 2 or corr.shape[-2:] != (n, n):
        raise ValueError(f"{name} must be [..., {n}, {n}], got {tuple(corr.shape)}")
    if not torch.isfinite(corr).all():
        raise ValueError(f"{name} matrix contains NaN or inf")
    if not torch.allclose(corr, corr.mT, atol=1e-10):
        raise ValueError(f"{name} matrix is not symmetric")
    if not torch.allclose(torch.diagonal(corr, dim1=-2, dim2=-1), torch.ones_like(corr[..., 0]), atol=1e-10):
        raise ValueError(f"{name} matrix must have a unit diagonal")
    if n > 1 and torch.linalg.eigvalsh(corr).min() <= 1e-12:
        raise ValueError(f"{name} matrix is not positive definite")
    return corr


class SphericalCoregionalizationKernel(Kernel):
    r"""A kernel over discrete task (agent) indices whose matrix is a learned correlation matrix.

    It goes where GPyTorch's :class:`~gpytorch.kernels.IndexKernel` goes: multiplied with a
    kernel over the continuous inputs, with the task index as a long input column.

    .. math::

        k(i, i') = C_{i i'}, \qquad C = L L^\top, \qquad
        L_{r k} = \cos\psi_{r,k+1} \prod_{l \le k} \sin\psi_{r,l}, \quad
        L_{r r} = \prod_{l \le r} \sin\psi_{r,l},

    with :math:`\psi = \pi \,\mathrm{sigmoid}(\theta)` and :math:`\theta` the
    ``n(n-1)/2`` unconstrained raw parameters (Pinheiro & Bates, 1996). Every row of
    :math:`L` has unit length, so :math:`C` is symmetric, unit-diagonal and positive
    semi-definite by construction, and ``C[0, r] = cos(psi_{r,1})``. ``theta = 0`` gives
    ``C = I``. Unlike the :math:`BB^\top + \mathrm{diag}(v)` form there is no saddle at the
    initial point.

    With ``learn_scales=True`` row ``r`` of ``L`` is scaled by ``exp(raw_log_scale[r])`` and
    :math:`C` becomes a covariance matrix. This is off by default: multiplied with a scaled
    input kernel :math:`\alpha^2 k_{SE}`, a covariance matrix is not identifiable
    (:math:`\alpha^2 C = (\alpha^2/c)(cC)`), so the magnitude belongs to :math:`\alpha^2` and
    the task matrix stays a correlation matrix.

    Args:
        num_tasks: number of tasks ``n`` (>= 1).
        batch_shape: batch of independent matrices, e.g. ``torch.Size([E])`` for one
            correlation per output.
        initial_correlation: optional ``[n, n]`` (or ``[*batch, n, n]``) starting matrix;
            default the identity.
        learn_scales: covariance variant, see above.

    Shapes:
        ``forward(i1 [*batch, N, 1], i2 [*batch, M, 1]) -> [*batch, N, M]`` (``[*batch, N]``
        with ``diag=True``). The indices may be long or whole floating-point values; an index
        outside ``[0, num_tasks)`` raises a one-line ValueError.
    """

    is_stationary = False

    def __init__(
        self,
        num_tasks: int,
        batch_shape: torch.Size = torch.Size([]),
        initial_correlation: torch.Tensor | None = None,
        learn_scales: bool = False,
        **kwargs,
    ):
        num_tasks = integer(num_tasks, "num_tasks", minimum=1)
        learn_scales = flag(learn_scales, "learn_scales")
        super().__init__(batch_shape=batch_shape, **kwargs)
        self.num_tasks = num_tasks
        self.learn_scales = learn_scales
        n_angles = num_tasks * (num_tasks - 1) // 2
        self.register_parameter("raw_angles", torch.nn.Parameter(torch.zeros(*self.batch_shape, n_angles)))
        self.register_constraint("raw_angles", Interval(0.0, math.pi))
        if learn_scales:
            self.register_parameter("raw_log_scale", torch.nn.Parameter(torch.zeros(*self.batch_shape, num_tasks)))
        if initial_correlation is not None:
            self.set_correlation(initial_correlation)

    @property
    def angles(self) -> torch.Tensor:
        """``[*batch, n(n-1)/2]`` spherical angles in (0, pi)."""
        return self.raw_angles_constraint.transform(self.raw_angles)

    @property
    def cholesky_factor(self) -> torch.Tensor:
        """``[*batch, n, n]`` lower-triangular factor (rows of unit length unless scaled)."""
        chol = spherical_cholesky(self.angles, self.num_tasks)
        if self.learn_scales:
            chol = chol * torch.exp(self.raw_log_scale).unsqueeze(-1)
        return chol

    @property
    def correlation(self) -> torch.Tensor:
        """``[*batch, n, n]`` correlation matrix (unit diagonal, PSD)."""
        chol = spherical_cholesky(self.angles, self.num_tasks)
        return chol @ chol.mT

    @property
    def covar_matrix(self) -> torch.Tensor:
        """``[*batch, n, n]`` task matrix (the correlation, or the covariance if scaled)."""
        chol = self.cholesky_factor
        return chol @ chol.mT

    def set_correlation(self, corr: torch.Tensor) -> None:
        """Set the raw angles so that :attr:`correlation` equals ``corr``.

        Args:
            corr: ``[n, n]`` or ``[*batch, n, n]`` symmetric, unit-diagonal, positive-definite.

        Raises:
            ValueError: if ``corr`` has the wrong shape or is not a valid correlation matrix.
        """
        n = self.num_tasks
        corr = check_correlation(corr, n).to(dtype=self.raw_angles.dtype, device=self.raw_angles.device)
        if corr.shape[:-2] not in (torch.Size([]), self.batch_shape):
            raise ValueError(
                f"correlation must be [{n}, {n}] or [{', '.join(map(str, self.batch_shape))}, {n}, {n}], "
                f"got {tuple(corr.shape)}"
            )
        psi = spherical_angles(corr).expand(*self.batch_shape, n * (n - 1) // 2)
        # keep the angles strictly inside (0, pi) so that the logit stays finite
        eps = 1e-12
        psi = psi.clamp(eps * math.pi, (1 - eps) * math.pi)
        self.initialize(raw_angles=self.raw_angles_constraint.inverse_transform(psi))

    def _task_indices(self, i: torch.Tensor, name: str) -> torch.Tensor:
        """The task indices of ``i [*batch, N, k]``, its first column, as long ``[*batch, N]``, each
        checked to be a task in ``[0, n)``."""
        col = i[..., 0]
        if col.is_floating_point() and not bool((col == col.round()).all()):
            raise ValueError(f"{name} must hold whole task indices, got {brief(col)}")
        idx = col.long()
        if idx.numel() and bool(((idx < 0) | (idx >= self.num_tasks)).any()):
            bad = idx[(idx < 0) | (idx >= self.num_tasks)][0].item()
            raise ValueError(f"{name} holds task index {bad}, outside [0, {self.num_tasks}) for {self.num_tasks} tasks")
        return idx

    def forward(self, i1: torch.Tensor, i2: torch.Tensor, diag: bool = False, **params) -> torch.Tensor:
        same = i2 is i1
        i1 = self._task_indices(i1, "x1")
        i2 = i1 if same else self._task_indices(i2, "x2")
        mat = self.covar_matrix  # [*batch, n, n]
        batch = torch.broadcast_shapes(i1.shape[:-1], i2.shape[:-1], mat.shape[:-2])
        mat = mat.expand(*batch, self.num_tasks, self.num_tasks)
        i1 = i1.expand(*batch, i1.shape[-1])
        i2 = i2.expand(*batch, i2.shape[-1])
        rows = torch.gather(mat, -2, i1.unsqueeze(-1).expand(*batch, i1.shape[-1], self.num_tasks))
        if diag:
            return torch.gather(rows, -1, i2.unsqueeze(-1)).squeeze(-1)
        return torch.gather(rows, -1, i2.unsqueeze(-2).expand(*batch, i1.shape[-1], i2.shape[-1]))
