"""RBF policy: the mean of a deterministic GP with a few Gaussian basis functions, squashed.

.. math::

    \\tilde\\pi(s) = \\sum_{i=1}^{N} w_i \\exp\\big(-\\tfrac12 (s - \\mu_i)^\\top \\Lambda^{-1} (s - \\mu_i)\\big),
    \\qquad \\pi(s) = u_{max} \\sin(\\tilde\\pi(s))

(the paper's ``θ_p = [w, μ, Λ]``, ``N = 10``). Its moments under a Gaussian ``s`` are the GP mean
formulas of :mod:`fleet_rl.models.moments` without noise terms, then the sine squashing.

``form="congp"`` is pilco-matlab's ``congp`` parametrisation of the same function: the parameters
are pseudo-targets ``t [N, U]`` at the centres ``μ`` and the length-scales ``Λ``, and
``w = σ_f^2 (K + σ_n^2 I)^{-1} t`` with ``K_ij = σ_f^2 exp(-½ (μ_i - μ_j)^T Λ^{-1} (μ_i - μ_j))``,
``σ_f = 1`` and ``σ_n = 0.01`` fixed (as ``congp.m`` fixes them, "to avoid numerical problems").
``form="pseudo"`` is the same with ``σ_f`` and ``σ_n`` trained as well (so the optimiser can shrink
the regulariser ``σ_n^2 / σ_f^2``). These are the same family of policies with different
parametrisations (and so different gradients).

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO. ICML 2011, §3 (policy representation).
"""

from __future__ import annotations

import math
from enum import Enum

import torch

from fleet_rl._checks import as_float64, brief, check_gaussian_batch, flag, integer, one_of
from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms, check_info, moment_match_ex, prepare
from fleet_rl.pilco.transforms import squash_moments

__all__ = ["PolicyForm", "Squash", "RBFPolicy", "PolicyBatch"]


class PolicyForm(str, Enum):
    """What the RBF policy trains (:class:`RBFPolicy`'s ``form``)."""

    weights = "weights"
    pseudo = "pseudo"
    congp = "congp"


class Squash(str, Enum):
    """The squashing of the RBF network's output into the action bounds."""

    sin = "sin"
    gsat = "gsat"


class RBFPolicy(torch.nn.Module):
    """Squashed RBF-network policy.

    Args:
        input_dim: policy input dimension ``D_p`` (e.g. ``[θ̇, sin θ, cos θ]``: 3).
        action_dim: ``U`` (1 for both swing-up tasks).
        u_max: action bound(s).
        num_basis: ``N`` basis functions (10 as in the paper).
        squash: ``"sin"`` or ``"gsat"`` (pilco-matlab's).
        form: ``"weights"`` (the weights ``w`` are parameters), ``"congp"`` (pilco-matlab's
            pseudo-targets and length-scales, ``σ_f = 1`` and ``σ_n = 0.01`` fixed) or
            ``"pseudo"`` (the same with ``σ_f`` and ``σ_n`` trained too, starting there).
        lengthscales: optional ``[D_p]`` initial length-scales (default all 1).
        noisy_input: in a rollout, compute the action moments from the state distribution with
            half the dynamics GP's noise variances added (pilco-matlab's ``propagate.m``: the real
            policy acts on noisy measurements); the action's cross-covariance with the latent
            state is then the latent state's covariance times ``S_noisy^{-1} Cov_noisy[s, u]``.
            A flag read by :func:`~fleet_rl.pilco.rollout.rollout`; :meth:`moments` is unchanged.
        centres: optional ``[N, D_p]`` initial centres (PILCO draws them from the start
            distribution); default standard normal draws from ``generator``.
        generator: seeds the initial centres and the small initial weights ``N(0, 0.1^2)``.

    Shapes:
        ``forward(s [B, D_p]) -> u [B, U]``; ``moments(m [B, D_p], S [B, D_p, D_p])``.
    """

    def __init__(
        self,
        input_dim: int,
        action_dim: int = 1,
        u_max: float = 1.0,
        num_basis: int = 10,
        squash: str = "sin",
        centres: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        form: str = "weights",
        lengthscales: torch.Tensor | None = None,
        noisy_input: bool = False,
    ):
        super().__init__()
        input_dim = integer(input_dim, "input_dim", minimum=1)
        action_dim = integer(action_dim, "action_dim", minimum=1)
        num_basis = integer(num_basis, "num_basis", minimum=1)
        if generator is not None and not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator or None, got {brief(generator)}")
        bound = torch.as_tensor(u_max, dtype=torch.float64)
        if (
            bound.dim() > 1
            or bound.numel() not in (1, action_dim)
            or not bool((bound > 0).all() & bound.isfinite().all())
        ):
            raise ValueError(f"u_max must be positive and finite, one bound or {action_dim}, got {brief(u_max)}")
        squash = one_of(squash, Squash, "squash")
        form = one_of(form, PolicyForm, "form")
        if centres is None:
            centres = torch.randn(num_basis, input_dim, generator=generator, dtype=torch.float64)
        centres = as_float64(centres, "centres")
        if centres.shape != (num_basis, input_dim):
            raise ValueError(f"centres must be [{num_basis}, {input_dim}], got {tuple(centres.shape)}")
        if lengthscales is None:
            lengthscales = torch.ones(input_dim, dtype=torch.float64)
        lengthscales = as_float64(lengthscales, "lengthscales")
        if lengthscales.shape != (input_dim,) or not bool((lengthscales > 0).all()):
            raise ValueError(f"lengthscales must be [{input_dim}] and positive, got {lengthscales.tolist()}")
        self.squash = squash
        self.form = form
        self.noisy_input = flag(noisy_input, "noisy_input")
        self.register_buffer("u_max", bound.expand(action_dim).clone())
        self.centres = torch.nn.Parameter(centres.clone())
        self.weights = torch.nn.Parameter(
            0.1 * torch.randn(num_basis, action_dim, generator=generator, dtype=torch.float64)
        )
        self.log_lengthscales = torch.nn.Parameter(torch.log(lengthscales))
        if form != "weights":
            signal, noise = torch.zeros((), dtype=torch.float64), torch.tensor(math.log(0.01), dtype=torch.float64)
            if form == "pseudo":
                self.log_signal_std, self.log_noise_std = torch.nn.Parameter(signal), torch.nn.Parameter(noise)
            else:  # congp: fixed, but part of the state_dict
                self.register_buffer("log_signal_std", signal)
                self.register_buffer("log_noise_std", noise)

    @property
    def action_dim(self) -> int:
        return self.weights.shape[1]

    def _stacked(self) -> dict[str, torch.Tensor]:
        """The parameters that define the policy's function, each with a leading problem dimension 1."""
        return {name: getattr(self, name).unsqueeze(0) for name in _PARAMS[self.form]}

    def signature(self) -> tuple:
        """What policies must share to be moment matched in one batch (:class:`PolicyBatch`)."""
        return (self.form, self.squash, self.noisy_input, tuple(self.centres.shape), tuple(self.u_max.tolist()))

    def _amplitude_and_weights(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(σ_f^2 [], β [N, U])`` with the network output ``σ_f^2 Σ_i β_i exp(...)``."""
        sf2, beta = _amplitude_and_weights(self.form, self._stacked())
        return sf2[0], beta[0]

    def _terms(self) -> PredictiveTerms:
        """The policy's moment-matching terms, with a problem dimension of 1 (``inputs [1, N, D_p]``)."""
        return _policy_terms(self.form, self._stacked())

    def unsquashed(self, s: torch.Tensor) -> torch.Tensor:
        """``[B, D_p] -> [B, U]`` RBF network output before squashing."""
        ls = torch.exp(self.log_lengthscales)
        r2 = (((s.unsqueeze(-2) - self.centres) / ls) ** 2).sum(-1)  # [B, N]
        sf2, beta = self._amplitude_and_weights()
        return sf2 * (torch.exp(-0.5 * r2) @ beta)  # sf2 = 1 exactly for the weights form

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        """Deterministic action ``[B, U]`` for policy inputs ``[B, D_p]``.

        Raises:
            ValueError: ``s`` is not ``[B, D_p]`` or not finite.
        """
        d = self.centres.shape[1]
        if not isinstance(s, torch.Tensor) or s.dim() != 2 or s.shape[1] != d:
            raise ValueError(f"policy inputs must be a [B, {d}] tensor, got {brief(s)}")
        if not bool(torch.isfinite(s).all()):
            raise ValueError("policy inputs contain NaN or inf")
        z = self.unsquashed(s)
        if self.squash == "sin":
            return self.u_max * torch.sin(z)
        return self.u_max * (9 * torch.sin(z) + torch.sin(3 * z)) / 8

    def prepared(self):
        """The policy's moment-matching terms, prepared once (valid until the parameters change)."""
        return prepare(self._terms())

    def moments(self, mean: torch.Tensor, cov: torch.Tensor, prepared=None):
        """Exact action moments for ``s ~ N(mean [B, D_p], cov [B, D_p, D_p])``.

        Args:
            prepared: the result of :meth:`prepared` for the current parameters (saves work in a
                rollout); computed here when omitted.

        Returns:
            ``(mean [B, U], cov [B, U, U], v [B, D_p, U])`` with ``Cov[s, u] = cov @ v``.

        Raises:
            ValueError: (one line) ``mean`` or ``cov`` of the wrong shape, not finite, or ``cov``
                not symmetric positive semi-definite.
        """
        check_gaussian_batch(mean, cov, self.centres.shape[1])
        mu, su, v, info = self.moments_ex(mean, cov, prepared)
        check_info(info, "policy input covariance")
        return mu, su, v

    def moments_ex(self, mean: torch.Tensor, cov: torch.Tensor, prepared=None):
        """:meth:`moments` without the check (:func:`~fleet_rl.models.moments.moment_match_ex`).

        Returns:
            ``(mean [B, U], cov [B, U, U], v [B, D_p, U], info [B])``, ``info`` non-zero where the
            input covariance was not positive semi-definite (the other outputs are then meaningless).
        """
        return _squashed_moments(self, mean, cov, self.prepared() if prepared is None else prepared)


# the parameters (or fixed buffers) that define each form's function
_PARAMS = {
    "weights": ("centres", "weights", "log_lengthscales"),
    "pseudo": ("centres", "weights", "log_lengthscales", "log_signal_std", "log_noise_std"),
    "congp": ("centres", "weights", "log_lengthscales", "log_signal_std", "log_noise_std"),
}


def _amplitude_and_weights(form: str, p: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(σ_f^2 [B], β [B, N, U])`` of ``B`` policies' stacked parameters ``p`` (``centres [B, N, D_p]``, ...)."""
    centres, weights = p["centres"], p["weights"]
    if form == "weights":
        return torch.ones(centres.shape[0], dtype=centres.dtype, device=centres.device), weights
    sf2 = torch.exp(2 * p["log_signal_std"])  # [B]
    ls = torch.exp(p["log_lengthscales"])  # [B, D_p]
    diff = (centres.unsqueeze(-2) - centres.unsqueeze(-3)) / ls[:, None, None, :]  # [B, N, N, D_p]
    k = sf2[:, None, None] * torch.exp(-0.5 * (diff**2).sum(-1))
    eye = torch.eye(k.shape[-1], dtype=k.dtype, device=k.device)
    k = k + torch.exp(2 * p["log_noise_std"])[:, None, None] * eye
    chol, info = torch.linalg.cholesky_ex(k)
    if bool((info != 0).any()):
        raise MomentMatchingError("the policy's pseudo-input kernel matrix is not positive definite")
    return sf2, torch.cholesky_solve(weights, chol)


def _policy_terms(form: str, p: dict[str, torch.Tensor]) -> PredictiveTerms:
    """Batched :class:`PredictiveTerms` (``inputs [B, N, D_p]``, ``beta [B, U, N]``) of stacked parameters."""
    sf2, beta = _amplitude_and_weights(form, p)
    b, _, u = beta.shape
    ls = torch.exp(p["log_lengthscales"]).unsqueeze(1).expand(b, u, -1)
    return PredictiveTerms(p["centres"], beta.mT, ls, sf2.unsqueeze(-1).expand(b, u))


def _squashed_moments(policy, mean, cov, prepared):
    m, s, v, info = moment_match_ex(prepared, mean, cov)
    mu, su, vu = squash_moments(m, s, policy.u_max, policy.squash)
    return mu, su, v @ vu, info


class PolicyBatch:
    """``B`` :class:`RBFPolicy` of one :meth:`~RBFPolicy.signature`, moment matched in one call.

    Each input distribution ``b`` of :meth:`moments_ex` goes through policy ``b``; the terms are
    stacked from the live parameters, so gradients reach every policy's own parameters.

    Args:
        policies: the ``B`` policies (at least one).
        device: where the stacked terms are moment matched (default: where the policies' parameters
            are). The policies stay where they are; gradients flow back to them through the copy.
    """

    def __init__(self, policies: list[RBFPolicy], device: torch.device | str | None = None):
        if not policies:
            raise ValueError("PolicyBatch needs at least one policy")
        sigs = {p.signature() for p in policies}
        if len(sigs) != 1:
            raise ValueError(f"policies of one batch must share form, squashing and sizes, got {sorted(sigs)}")
        self.policies = list(policies)
        first = policies[0]
        self.device = first.u_max.device if device is None else torch.device(device)
        self.moved = self.device != first.u_max.device
        self.form, self.squash, self.noisy_input = first.form, first.squash, first.noisy_input
        self.u_max = first.u_max.to(self.device)

    def __len__(self) -> int:
        return len(self.policies)

    def prepared(self):
        """The stacked terms of all policies, prepared (``B' = B``)."""
        if len(self.policies) == 1 and not self.moved:  # the same terms, through the policy's own method
            return self.policies[0].prepared()
        names = _PARAMS[self.form]
        stacked = {n: torch.stack([getattr(p, n) for p in self.policies]).to(self.device) for n in names}
        return prepare(_policy_terms(self.form, stacked))

    def moments_ex(self, mean: torch.Tensor, cov: torch.Tensor, prepared=None):
        """:meth:`RBFPolicy.moments_ex` with policy ``b`` at ``N(mean[b] [D_p], cov[b])``, ``mean [B, D_p]``."""
        return _squashed_moments(self, mean, cov, self.prepared() if prepared is None else prepared)
