"""The dependent-GP dynamics model: one exact GP per output, kernel SE-ARD(x) x C(agent).

Every training sample carries the index of the agent that observed it. For output ``e``

.. math::

    k([x, i], [x', i']) = \\alpha_e^2 \\exp\\big(-\\tfrac12 (x - x')^\\top \\Lambda_e^{-1} (x - x')\\big)\\, C_{i i'}

with ``C`` an agents x agents correlation matrix in the spherical parametrisation
(:class:`~fleet_rl.kernels.SphericalCoregionalizationKernel`). The baselines are couplings of
this one model: ``dependent`` learns ``C``; ``pooled`` fixes ``C`` to all-ones (one process for
all samples, angles frozen at 0); ``independent`` fixes ``C = I`` (angles frozen at pi/2).

References:
    E. V. Bonilla, K. M. A. Chai and C. K. I. Williams. Multi-task Gaussian process
    prediction. NeurIPS 20, 2008.
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from enum import Enum

import gpytorch
import torch
from gpytorch.constraints import GreaterThan, Positive
from gpytorch.kernels import RBFKernel, ScaleKernel

from fleet_rl._checks import as_float64, brief, check_gaussian_batch, flag, integer, one_of, positive
from fleet_rl.kernels import SphericalCoregionalizationKernel, check_correlation
from fleet_rl.models.exact_mll import CholeskyError, exact_mll, robust_cholesky
from fleet_rl.models.fit import FitReport, fit_marginal_likelihood
from fleet_rl.models.moments import PredictiveTerms, check_info, moment_match_ex, prepare
from fleet_rl.models.posterior import Posterior, agent_terms, exact_posterior, fitc_posterior, inducing_subset
from fleet_rl.models.posterior import predict as exact_predict

__all__ = ["DependentGP", "Coupling", "Posterior"]

log = logging.getLogger(__name__)


class Coupling(str, Enum):
    """How the model couples the agents: ``C`` learned, all-ones, or the identity."""

    dependent = "dependent"
    pooled = "pooled"
    independent = "independent"


class _BatchedExactGP(gpytorch.models.ExactGP):
    """GPyTorch exact GP batched over the ``E`` outputs; inputs ``[E, n, D + 1]``."""

    def __init__(self, train_x, train_y, likelihood, covar_module):
        super().__init__(train_x, train_y, likelihood)
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=train_y.shape[:-1])
        self.covar_module = covar_module

    def forward(self, x):
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def _count(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def _above_one(value, name: str) -> float:
    v = positive(value, name)
    if v <= 1.0:
        raise ValueError(f"{name} must be a finite number > 1, got {value!r}")
    return v


def _check_fitc(sparse_threshold, num_inducing, inducing_seed, inducing_jitter) -> None:
    if sparse_threshold is not None and (
        isinstance(sparse_threshold, bool) or not isinstance(sparse_threshold, int) or sparse_threshold < 0
    ):
        raise ValueError(f"sparse_threshold must be None or a non-negative integer, got {sparse_threshold!r}")
    if isinstance(num_inducing, bool) or not isinstance(num_inducing, int) or num_inducing < 1:
        raise ValueError(f"num_inducing must be a positive integer, got {num_inducing!r}")
    if isinstance(inducing_seed, bool) or not isinstance(inducing_seed, int):
        raise ValueError(f"inducing_seed must be an integer, got {inducing_seed!r}")
    if not (isinstance(inducing_jitter, int | float) and math.isfinite(inducing_jitter) and inducing_jitter >= 0):
        raise ValueError(f"inducing_jitter must be a finite number >= 0, got {inducing_jitter!r}")


class DependentGP(torch.nn.Module):
    """Dependent (multi-task) GP dynamics model, one exact GP per output dimension.

    The hyperparameters live in a GPyTorch ``ExactGP`` whose kernel is ``ScaleKernel(RBFKernel)``
    times :class:`~fleet_rl.kernels.SphericalCoregionalizationKernel`. The marginal likelihood and
    every posterior (exact, FITC, :meth:`predict`) build their kernel matrices with one SE-ARD
    (:func:`~fleet_rl.models.posterior.kernel_matrix`), equal to GPyTorch's to rounding.

    Args:
        num_agents: number of agents ``A`` (>= 1).
        coupling: ``"dependent"`` (C learned), ``"pooled"`` (C = all-ones) or
            ``"independent"`` (C = I).
        shared_correlation: one ``[A, A]`` correlation for all outputs (default, as the paper's
            Figure 2 reports) or one per output (``[E, A, A]``).
        noise_floor: lower bound of the noise variances.
        max_jitter_tries: how many times the Cholesky jitter escalates (x10 from 1e-10 of the
            mean diagonal) before a factorisation (:meth:`fit`, the posterior, FITC's) raises.
        fit_iterations: L-BFGS iterations of a fit from data-based initial values.
        refit_iterations, refit_tolerance: L-BFGS iteration cap and stopping rule
            (``tolerance_change`` on the per-sample loss) of a fit that continues from a previous
            fit's hyperparameters (:meth:`fit`'s ``warm_start``), as pilco-matlab's ``train.m``
            continues from ``gpmodel.hyp``. ``refit_iterations=None`` ignores warm starts: every
            fit starts from the data.
        snr_max, lengthscale_max: PILCO-style penalty (hypCurb): the signal-to-noise ratio
            ``alpha/sigma`` above ``snr_max`` and lengthscales above ``lengthscale_max`` times
            the input spread are penalised steeply.
        initial_correlation: optional starting ``[A, A]`` correlation for ``dependent``.
        sparse_threshold, num_inducing: moment matching uses the FITC approximation with
            ``num_inducing`` inducing inputs when ``n > sparse_threshold`` (``None``: never), as
            pilco-matlab does for ``n > 300``. The inducing inputs are a random subset (seeded by
            ``inducing_seed``, which also draws ``fit_subset``'s samples) of the training inputs
            with their agent labels; the hyperparameters are those of the exact
            marginal-likelihood fit.
        fit_subset: maximise the marginal likelihood on at most this many samples (``None``: on
            all of them, as pilco-matlab does; at least ``num_agents``), an equal share of every
            agent's (all of an agent's that has fewer), drawn at random, seeded by
            ``inducing_seed``; the model is then conditioned on all the samples with the
            hyperparameters found. The fit's cost is ``O(fit_subset^3)`` instead of ``O(n^3)``,
            which keeps a large fleet's fit bounded.
        inducing_jitter: ridge added to the inducing inputs' kernel matrix, relative to each
            output's signal variance: ``K_mm + inducing_jitter * alpha_e^2 I`` (pilco-matlab's FITC
            adds an absolute ``1e-6``). Without it ``K_mm`` of a smooth output (long lengthscales,
            300 of thousands of points) has condition numbers near ``1e16``; the weights
            ``K_mm^{-1} - Σ^{-1}`` then reach ``1e15`` and the moment-matched variance can lose all
            its digits (even its sign). The default ``1e-8`` bounds the condition number by about
            ``1 + 1e8 m`` and keeps the ridge's own perturbation at the size of FITC's
            approximation error on the models checked; a larger ridge perturbs more (linearly in
            it; ``docs/settings.md``, "FITC's ridge"). ``0`` gives the plain FITC, which equals the
            exact GP when every point is inducing.

    Shapes:
        ``fit(inputs [n, D], targets [n, E], agents [n])``;
        ``predict(inputs [m, D], agent) -> (mean [m, E], var [m, E])``.
    """

    def __init__(
        self,
        num_agents: int,
        coupling: Coupling | str = "dependent",
        shared_correlation: bool = True,
        noise_floor: float = 1e-6,
        max_jitter_tries: int = 6,
        fit_iterations: int = 100,
        refit_iterations: int | None = 25,
        refit_tolerance: float = 1e-6,
        snr_max: float = 500.0,
        lengthscale_max: float = 100.0,
        initial_correlation: torch.Tensor | None = None,
        sparse_threshold: int | None = 300,
        num_inducing: int = 300,
        inducing_seed: int = 0,
        inducing_jitter: float = 1e-8,
        fit_subset: int | None = None,
    ):
        super().__init__()
        num_agents = integer(num_agents, "num_agents", minimum=1)
        coupling = one_of(coupling, Coupling, "coupling")
        shared_correlation = flag(shared_correlation, "shared_correlation")
        if initial_correlation is not None:
            if coupling != "dependent":
                raise ValueError("initial_correlation is only used with coupling='dependent'")
            initial_correlation = check_correlation(initial_correlation, num_agents, "initial_correlation")
            if shared_correlation and initial_correlation.dim() > 2:
                a = num_agents
                shape = tuple(initial_correlation.shape)
                raise ValueError(f"initial_correlation must be [{a}, {a}] with shared_correlation=True, got {shape}")
        self.num_agents = num_agents
        self.coupling = coupling
        self.shared_correlation = shared_correlation
        self.noise_floor = positive(noise_floor, "noise_floor")
        self.max_jitter_tries = _count(max_jitter_tries, "max_jitter_tries")
        self.fit_iterations = _count(fit_iterations, "fit_iterations")
        self.refit_iterations = None if refit_iterations is None else _count(refit_iterations, "refit_iterations")
        self.refit_tolerance = positive(refit_tolerance, "refit_tolerance")
        self.last_fit: FitReport | None = None  # what the last fit() did
        self.snr_max = _above_one(snr_max, "snr_max")  # the penalty divides by log(snr_max)
        self.lengthscale_max = _above_one(lengthscale_max, "lengthscale_max")
        self._initial_correlation = initial_correlation
        _check_fitc(sparse_threshold, num_inducing, inducing_seed, inducing_jitter)
        self._fitc = (sparse_threshold, int(num_inducing), int(inducing_seed), float(inducing_jitter))
        self.fit_subset = None if fit_subset is None else integer(fit_subset, "fit_subset", minimum=num_agents)
        self._sparse: Posterior | None = None
        self._inducing: torch.Tensor | None = None
        self._gp: _BatchedExactGP | None = None
        self._posterior: Posterior | None = None
        self._input_std: torch.Tensor | None = None

    # ------------------------------------------------------------------ data and modules
    def _check_data(self, inputs, targets, agents):
        x = as_float64(inputs, "inputs", ndim=2)
        y = as_float64(targets, "targets", ndim=2)
        if x.shape[1] == 0 or y.shape[1] == 0:
            raise ValueError(
                f"inputs and targets need at least one column, got shapes {tuple(x.shape)}, {tuple(y.shape)}"
            )
        t = self._agent_labels(agents, "agents")
        if t.dim() != 1:
            raise ValueError(f"agents must be a 1-d tensor, got shape {tuple(t.shape)}")
        if not (x.shape[0] == y.shape[0] == t.shape[0]):
            raise ValueError(
                f"inputs, targets and agents must have the same length, got {x.shape[0]}, {y.shape[0]}, {t.shape[0]}"
            )
        if x.shape[0] == 0:
            raise ValueError("no training data")
        return x, y, t

    def _agent_labels(self, agents, name: str) -> torch.Tensor:
        """``agents`` (an int, a sequence or a tensor of agent indices) as a long tensor, checked to
        hold integers in ``[0, num_agents)``."""

        def bad() -> ValueError:
            return ValueError(f"{name} must hold integer agent indices, got {brief(agents)}")

        if agents is None or isinstance(agents, str):
            raise bad()
        try:
            t = torch.as_tensor(agents)
        except (TypeError, ValueError, RuntimeError):
            raise bad() from None
        if t.dtype == torch.bool or t.is_complex():
            raise bad()
        if t.is_floating_point() and (not torch.isfinite(t).all() or (t != t.round()).any()):
            raise bad()
        t = t.long()
        if t.numel() and (t.min() < 0 or t.max() >= self.num_agents):
            first = t[(t < 0) | (t >= self.num_agents)][0].item()
            raise ValueError(f"agent index {first} out of range for {self.num_agents} agents")
        return t

    def _build(self, x: torch.Tensor, y: torch.Tensor, t: torch.Tensor) -> None:
        n, d = x.shape
        e = y.shape[1]
        batch = torch.Size([e])
        rbf = RBFKernel(
            ard_num_dims=d, batch_shape=batch, active_dims=tuple(range(d)), lengthscale_constraint=Positive()
        )
        se = ScaleKernel(rbf, batch_shape=batch, outputscale_constraint=Positive())
        task_batch = torch.Size([]) if self.shared_correlation else batch
        task = SphericalCoregionalizationKernel(self.num_agents, batch_shape=task_batch, active_dims=(d,))
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=batch, noise_constraint=GreaterThan(self.noise_floor)
        )
        train_x, train_y = self._stack(x, t, e), y.mT.contiguous()
        gp = _BatchedExactGP(train_x, train_y, likelihood, se * task).double()
        self._gp = gp
        self._freeze_coupling()

    @staticmethod
    def _stack(x: torch.Tensor, t: torch.Tensor, e: int) -> torch.Tensor:
        """``[n, D], [n] -> [E, n, D + 1]`` with the agent index as the last column."""
        xt = torch.cat([x, t.to(x.dtype).unsqueeze(-1)], dim=-1)
        return xt.unsqueeze(0).expand(e, *xt.shape)

    def _freeze_coupling(self) -> None:
        task = self.task_kernel
        if self.coupling == "pooled":
            # psi = pi * sigmoid(-inf) = 0 exactly: every row of L is e_0, so C is all-ones
            task.raw_angles.data.fill_(-math.inf)
            task.raw_angles.requires_grad_(False)
        elif self.coupling == "independent":
            # psi = pi/2 to the last bit, with the constraint's bounds as stored (its upper bound
            # pi is rounded to float32 by GPyTorch): C = I to 1e-16
            con = task.raw_angles_constraint
            half = (math.pi / 2 - con.lower_bound) / (con.upper_bound - con.lower_bound)
            task.raw_angles.data.copy_(torch.logit(half.to(task.raw_angles.dtype)).expand_as(task.raw_angles))
            task.raw_angles.requires_grad_(False)
        elif self._initial_correlation is not None:
            task.set_correlation(self._initial_correlation)

    def _require_data(self) -> _BatchedExactGP:
        if self._gp is None:
            raise RuntimeError("the model has no data: call fit() or set_data() first")
        return self._gp

    # ------------------------------------------------------------------ accessors
    @property
    def sparse_threshold(self) -> int | None:
        """Moment matching uses FITC above this many training samples (``None``: never)."""
        return self._fitc[0]

    @property
    def num_inducing(self) -> int:
        """FITC's number of inducing inputs ``M``."""
        return self._fitc[1]

    @property
    def inducing_seed(self) -> int:
        """Seed of FITC's random subset of inducing inputs (and of the fit's, ``fit_subset``)."""
        return self._fitc[2]

    @property
    def inducing_jitter(self) -> float:
        """FITC's ridge on ``K_mm``, relative to each output's signal variance."""
        return self._fitc[3]

    @property
    def task_kernel(self) -> SphericalCoregionalizationKernel:
        return self._require_data().covar_module.kernels[1]

    @property
    def _scale_kernel(self) -> ScaleKernel:
        return self._require_data().covar_module.kernels[0]

    @property
    def train_inputs(self) -> torch.Tensor:
        """``[n, D]`` training inputs."""
        return self._require_data().train_inputs[0][0, :, :-1]

    @property
    def train_agents(self) -> torch.Tensor:
        """``[n]`` agent index of each training sample."""
        return self._require_data().train_inputs[0][0, :, -1].long()

    @property
    def train_targets(self) -> torch.Tensor:
        """``[n, E]`` training targets."""
        return self._require_data().train_targets.mT

    @property
    def num_outputs(self) -> int:
        return self._require_data().train_targets.shape[0]

    @property
    def lengthscales(self) -> torch.Tensor:
        """``[E, D]`` ARD lengthscales."""
        return self._scale_kernel.base_kernel.lengthscale.squeeze(-2)

    @property
    def signal_variances(self) -> torch.Tensor:
        """``[E]`` signal variances alpha_e^2."""
        return self._scale_kernel.outputscale

    @property
    def noise_variances(self) -> torch.Tensor:
        """``[E]`` noise variances sigma_e^2."""
        return self._require_data().likelihood.noise.squeeze(-1)

    @property
    def correlation(self) -> torch.Tensor:
        """The ``[A, A]`` (shared) or ``[E, A, A]`` (per-output) correlation matrix."""
        return self.task_kernel.correlation

    def correlation_per_output(self) -> torch.Tensor:
        """``[E, A, A]`` correlation broadcast over outputs."""
        c = self.correlation
        return c.expand(self.num_outputs, self.num_agents, self.num_agents)

    # ------------------------------------------------------------------ setting things
    def set_data(self, inputs, targets, agents) -> DependentGP:
        """Store training data without fitting (hyperparameters initialised from the data).

        Args:
            inputs: ``[n, D]``; targets: ``[n, E]``; agents: ``[n]`` long agent indices.
        """
        x, y, t = self._check_data(inputs, targets, agents)
        self._build(x, y, t)
        self._initialise(x, y)
        self._invalidate()
        return self

    def set_hyperparameters(
        self,
        lengthscales=None,
        signal_variances=None,
        noise_variances=None,
        correlation=None,
    ) -> DependentGP:
        """Set hyperparameters explicitly instead of fitting them.

        Args:
            lengthscales: ``[E, D]``; signal_variances: ``[E]``; noise_variances: ``[E]``;
            correlation: ``[A, A]`` (or ``[E, A, A]`` per output), ``dependent`` only.

        Raises:
            ValueError: (one line) a bad value; then nothing is changed.
        """
        gp = self._require_data()
        e, d = self.num_outputs, self.train_inputs.shape[1]
        # every argument is checked before anything is written
        ls = sv = nv = corr = None
        if lengthscales is not None:
            ls = as_float64(lengthscales, "lengthscales", ndim=2)
            if ls.shape != (e, d) or (ls <= 0).any():
                raise ValueError(f"lengthscales must be positive with shape ({e}, {d}), got {tuple(ls.shape)}")
        if signal_variances is not None:
            sv = as_float64(signal_variances, "signal_variances", ndim=1)
            if sv.shape != (e,) or (sv <= 0).any():
                raise ValueError(f"signal_variances must be positive with shape ({e},)")
        if noise_variances is not None:
            nv = as_float64(noise_variances, "noise_variances", ndim=1)
            if nv.shape != (e,) or (nv < self.noise_floor).any():
                raise ValueError(f"noise_variances must be >= noise_floor={self.noise_floor} with shape ({e},)")
        if correlation is not None:
            if self.coupling != "dependent":
                raise ValueError(f"the correlation is fixed for coupling={self.coupling!r}")
            corr = check_correlation(correlation, self.num_agents)
            batch = self.task_kernel.batch_shape
            if corr.shape[:-2] not in (torch.Size([]), batch):
                a = self.num_agents
                raise ValueError(f"correlation must be [{a}, {a}] or [{e}, {a}, {a}], got {tuple(corr.shape)}")
        with torch.no_grad():
            if ls is not None:
                self._scale_kernel.base_kernel.lengthscale = ls.unsqueeze(-2)
            if sv is not None:
                self._scale_kernel.outputscale = sv
            if nv is not None:
                gp.likelihood.noise = nv.unsqueeze(-1)
            if corr is not None:
                self.task_kernel.set_correlation(corr)
        self._invalidate()
        return self

    def _initialise(self, x: torch.Tensor, y: torch.Tensor) -> None:
        """Lengthscales from the input spread, signal and noise from the target spread."""
        n = x.shape[0]
        x_std = x.std(0) if n > 1 else torch.ones(x.shape[1], dtype=x.dtype)
        x_std = torch.where(x_std > 1e-8, x_std, torch.ones_like(x_std))
        y_var = y.var(0) if n > 1 else torch.ones(y.shape[1], dtype=y.dtype)
        y_var = torch.clamp(y_var, min=100 * self.noise_floor)
        self._input_std = x_std
        with torch.no_grad():
            self._scale_kernel.base_kernel.lengthscale = x_std.expand(y.shape[1], -1).unsqueeze(-2).clone()
            self._scale_kernel.outputscale = y_var.clone()
            self._require_data().likelihood.noise = (y_var / 100).unsqueeze(-1)

    def _invalidate(self) -> None:
        self._posterior = None
        self._sparse = None
        self._prepared = {}  # predict_moments' prepared terms, by (agent, sparse)
        if self._gp is not None:
            self._gp.train()  # drops GPyTorch's prediction caches

    # ------------------------------------------------------------------ likelihood
    def _cholesky(self, k: torch.Tensor) -> torch.Tensor:
        """Cholesky of ``[E, n, n]`` with bounded, escalating jitter per output."""
        return robust_cholesky(k, self.max_jitter_tries)

    def marginal_log_likelihood(self) -> torch.Tensor:
        """Exact log marginal likelihood summed over outputs (a scalar, analytic gradients)."""
        return exact_mll(
            self.train_inputs,
            self.train_agents,
            self._require_data().train_targets,
            self.lengthscales,
            self.signal_variances,
            self.noise_variances,
            self.task_kernel.covar_matrix.expand(self.num_outputs, self.num_agents, self.num_agents),
            self.max_jitter_tries,
        )

    def penalty(self) -> torch.Tensor:
        """PILCO-style hyperparameter curb: steep power-30 penalty on extreme SNR and lengthscales."""
        p = 30
        log_ls = torch.log(self.lengthscales)  # [E, D]
        log_std = torch.log(self._input_std).unsqueeze(0)
        pen_ls = (((log_ls - log_std) / math.log(self.lengthscale_max)) ** p).sum()
        log_snr = 0.5 * (torch.log(self.signal_variances) - torch.log(self.noise_variances))
        pen_snr = ((log_snr / math.log(self.snr_max)) ** p).sum()
        return pen_ls + pen_snr

    def fit(self, inputs, targets, agents, warm_start: Mapping[str, torch.Tensor] | None = None) -> DependentGP:
        """Maximise the exact marginal likelihood (float64, L-BFGS) on the given data.

        Args:
            inputs: ``[n, D]`` state-action inputs.
            targets: ``[n, E]`` state differences.
            agents: ``[n]`` long agent index of each sample.
            warm_start: a previous fit's :meth:`hyperparameter_state` (of a model with the same
                agents, inputs and outputs). The fit then starts there, with ``refit_iterations``
                and ``refit_tolerance``; where that start is unusable (another shape, a non-finite
                value, or a likelihood that is not finite there) it falls back to the data-based
                start and ``fit_iterations``, with a warning. Ignored when ``refit_iterations`` is
                ``None``.

        Returns:
            ``self``; :attr:`last_fit` is the :class:`~fleet_rl.models.fit.FitReport` of the fit.
        """
        x, y, t = self._check_data(inputs, targets, agents)
        rows = self._fit_rows(t)
        if rows is None:
            self.set_data(x, y, t)
            self.last_fit = self._fit_from(warm_start)
        else:  # fit on the subset, then condition on everything with the hyperparameters found
            self.set_data(x[rows], y[rows], t[rows])
            self.last_fit = self._fit_from(warm_start)
            fitted = self._require_data().state_dict()
            self.set_data(x, y, t)
            self._require_data().load_state_dict(fitted)
        self._invalidate()
        return self

    def hyperparameter_state(self) -> dict[str, torch.Tensor]:
        """The fitted hyperparameters (the GPyTorch modules' raw parameters, copied): what
        :meth:`fit`'s ``warm_start`` continues from, and what a checkpoint keeps of a model."""
        return {k: v.detach().clone() for k, v in self._require_data().named_parameters()}

    def _fit_from(self, warm_start: Mapping[str, torch.Tensor] | None) -> FitReport:
        """Fit the current data from ``warm_start`` if it is usable there, else from the data."""
        if warm_start is None or self.refit_iterations is None:
            return fit_marginal_likelihood(self, self.fit_iterations)
        reason = self._load_warm_start(warm_start)
        if reason is None:
            try:  # raises where the likelihood is not finite at the warm start itself
                return fit_marginal_likelihood(self, self.refit_iterations, self.refit_tolerance, start="warm")
            except (FloatingPointError, CholeskyError) as err:
                reason = f"its likelihood cannot be evaluated there: {str(err).splitlines()[0]}"
        log.warning("warm start of the GP fit not usable (%s): starting from the data", reason)
        self.set_data(self.train_inputs, self.train_targets, self.train_agents)  # the data-based start
        return fit_marginal_likelihood(self, self.fit_iterations, start="fallback")

    def _load_warm_start(self, warm_start: Mapping[str, torch.Tensor]) -> str | None:
        """Load ``warm_start`` into the modules; ``None``, or why it is not usable (a missing or
        extra parameter, another shape, a non-finite value); the caller rebuilds the modules then."""
        gp = self._require_data()
        own = dict(gp.named_parameters())
        if not isinstance(warm_start, Mapping) or set(warm_start) != set(own):
            return "its parameters are not this model's"
        for k, v in warm_start.items():
            if not isinstance(v, torch.Tensor) or v.shape != own[k].shape:
                return f"{k} has another shape"
            frozen = k.endswith("raw_angles") and self.coupling != "dependent"
            if not frozen and not bool(torch.isfinite(v).all()):
                return f"{k} is not finite"
        if self.coupling != "dependent":  # C stays the coupling's own
            warm_start = {k: (own[k] if k.endswith("raw_angles") else v) for k, v in warm_start.items()}
        with torch.no_grad():
            for k, v in warm_start.items():
                own[k].copy_(v)
        self._invalidate()
        return None

    def _fit_rows(self, agents: torch.Tensor) -> torch.Tensor | None:
        """The ``[fit_subset]`` sample indices (ascending) that the fit uses, or ``None`` for all.

        Every agent's samples are put in a random order (seeded by ``inducing_seed``), and the
        samples are taken by their rank in that order, round after round over the agents, so
        that every agent gets an equal share unless it has fewer samples.
        """
        n = agents.shape[0]
        if self.fit_subset is None or n <= self.fit_subset:
            return None
        order = torch.randperm(n, generator=torch.Generator().manual_seed(self.inducing_seed))
        rank = torch.empty(n, dtype=torch.long)
        for a in agents.unique():
            mine = order[agents[order] == a]
            rank[mine] = torch.arange(mine.shape[0])
        key = rank * self.num_agents + agents  # round by round, agent by agent
        return key.argsort(stable=True)[: self.fit_subset].sort().values

    # ------------------------------------------------------------------ prediction
    def posterior(self) -> Posterior:
        """Cached exact factorisation ``(chol, beta, K^{-1})`` of the current model (``[E, n, n]``
        etc.; :func:`~fleet_rl.models.posterior.exact_posterior`)."""
        if self._posterior is None:
            self._posterior = exact_posterior(self)
        return self._posterior

    def predict(self, inputs, agent, observation_noise: bool = False, chunk: int = 1024):
        """The exact posterior of each output at deterministic inputs for an agent.

        Args:
            inputs: ``[m, D]`` test inputs.
            agent: an ``int`` or a ``[m]`` long tensor of agent indices.
            observation_noise: add the noise variance (predict observations, not the latent).
            chunk: test inputs per block (bounds the ``[E, n, chunk]`` cross-kernel held at once).

        Returns:
            ``(mean [m, E], var [m, E])``.
        """
        self._require_data()
        x = as_float64(inputs, "inputs", ndim=2)
        d = self.train_inputs.shape[1]
        if x.shape[1] != d:
            raise ValueError(f"inputs must have {d} columns, got {x.shape[1]}")
        a = self._agent_labels(agent, "agent")
        a = a.expand(x.shape[0]) if a.dim() == 0 else a
        if a.shape != (x.shape[0],):
            raise ValueError(f"agent must be an int or a [{x.shape[0]}] tensor, got shape {tuple(a.shape)}")
        chunk = integer(chunk, "chunk", minimum=1)
        return exact_predict(self, x, a, observation_noise, chunk)

    # ------------------------------------------------------------------ moment matching
    def uses_sparse(self) -> bool:
        """Whether :meth:`predictive_terms` uses the FITC approximation by default."""
        return self.sparse_threshold is not None and self.train_inputs.shape[0] > self.sparse_threshold

    def sparse_posterior(self, inducing: torch.Tensor | None = None, **fitc) -> tuple[torch.Tensor, Posterior]:
        """FITC factorisation: ``(inducing indices [M], Posterior(chol, beta [E, M], k_inv [E, M, M]))``
        (:func:`~fleet_rl.models.posterior.fitc_posterior`).

        Args:
            inducing: optional ``[M]`` indices of training points to use as inducing inputs
                (default: a random subset of ``num_inducing``, seeded by ``inducing_seed``).
            **fitc: ``num_inducing``, ``inducing_seed``, ``inducing_jitter`` for this call instead
                of the model's own; the model's own result is cached.
        """
        settings = self._fitc_settings(fitc)
        default = inducing is None and settings == self._fitc_settings({})
        if default and self._sparse is not None:
            return self._inducing, self._sparse
        num_inducing, seed, jitter = settings
        if inducing is None:
            inducing = inducing_subset(self.train_inputs.shape[0], num_inducing, seed)
        else:
            inducing = self._check_inducing(inducing)
        inducing, post = fitc_posterior(self, inducing, jitter)
        if default:
            self._inducing, self._sparse = inducing, post
        return inducing, post

    def _check_inducing(self, inducing) -> torch.Tensor:
        """``inducing`` checked to be distinct indices of training points: ``[M]`` long, ``M >= 1``."""
        n = self.train_inputs.shape[0]
        bad = f"inducing must be distinct integer indices in [0, {n}), got {brief(inducing)}"
        try:
            idx = torch.as_tensor(inducing)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(bad) from None
        if idx.dim() != 1 or idx.numel() == 0 or idx.dtype == torch.bool or idx.is_floating_point():
            raise ValueError(bad)
        if idx.min() < 0 or idx.max() >= n or idx.unique().numel() != idx.numel():
            raise ValueError(bad)
        return idx.long()

    def _fitc_settings(self, fitc: dict) -> tuple[int, int, float]:
        unknown = set(fitc) - {"num_inducing", "inducing_seed", "inducing_jitter"}
        if unknown:
            raise TypeError(f"unknown FITC setting(s) {sorted(unknown)}")
        num = fitc.get("num_inducing", self.num_inducing)
        seed = fitc.get("inducing_seed", self.inducing_seed)
        jitter = fitc.get("inducing_jitter", self.inducing_jitter)
        _check_fitc(self.sparse_threshold, num, seed, jitter)
        return int(num), int(seed), float(jitter)

    def predictive_terms(self, agent: int, sparse: bool | None = None, **fitc) -> PredictiveTerms:
        """Weights and inverse for moment matching the predictions of ``agent``.

        The agent's row ``c = C[agent, t_j]`` weights every training (or inducing) point:
        ``beta~ = c ∘ beta``, ``K~^{-1} = (c c^T) ∘ K^{-1}``. All tensors are detached (the model is
        fixed during policy search).

        Args:
            agent: the agent whose process predicts.
            sparse: use FITC (:meth:`sparse_posterior`); default :meth:`uses_sparse`.
            **fitc: FITC settings for this call (:meth:`sparse_posterior`).
        """
        agent = self._agent_index(agent)
        self._fitc_settings(fitc)
        sparse = self.uses_sparse() if sparse is None else flag(sparse, "sparse")
        if sparse:
            idx, post = self.sparse_posterior(**fitc)
        else:
            idx, post = None, self.posterior()
        return agent_terms(self, agent, idx, post)

    def _agent_index(self, agent) -> int:
        """``agent`` checked to be one agent index."""
        t = self._agent_labels(agent, "agent")
        if t.dim() != 0:
            raise ValueError(f"agent must be one agent index, got {brief(agent)}")
        return int(t)

    def predict_moments(self, mean, cov, agent: int, observation_noise: bool = False, sparse: bool | None = None):
        """Exact predictive moments of the state difference for a Gaussian input.

        Args:
            mean: ``[D]`` or ``[B, D]`` input mean.
            cov: ``[D, D]`` or ``[B, D, D]`` input covariance.
            agent: the agent whose process predicts.
            observation_noise: add the noise variances (observations instead of the latent).
            sparse: use the FITC approximation; default :meth:`uses_sparse` (``n > sparse_threshold``).

        Returns:
            ``(mean [E], cov [E, E], cross [D, E])`` (with a leading ``B`` for batched input), where
            ``cross = Cov[x, Δ]`` itself.

        Raises:
            ValueError: shapes that do not match the model's inputs, a non-finite mean or covariance,
                or a covariance that is not symmetric positive semi-definite.
        """
        m = torch.as_tensor(mean, dtype=torch.float64)
        s = torch.as_tensor(cov, dtype=torch.float64)
        self._require_data()
        single, d = m.dim() == 1, self.train_inputs.shape[1]
        if single and (m.shape != (d,) or s.shape != (d, d)):
            raise ValueError(f"mean must be [{d}] and cov [{d}, {d}], got {tuple(m.shape)} and {tuple(s.shape)}")
        m, s = (m.unsqueeze(0), s.unsqueeze(0)) if single else (m, s)
        check_gaussian_batch(m, s, d)
        observation_noise = flag(observation_noise, "observation_noise")
        agent, sparse = self._agent_index(agent), self.uses_sparse() if sparse is None else flag(sparse, "sparse")
        key = (agent, sparse)
        cache = self.__dict__.setdefault("_prepared", {})
        if key not in cache:  # the terms hold until the data or hyperparameters change (_invalidate)
            cache[key] = prepare(self.predictive_terms(agent, sparse))
        mu, sigma, v, info = moment_match_ex(cache[key], m, s, observation_noise)
        check_info(info, "input covariance")
        cross = s @ v
        return (mu[0], sigma[0], cross[0]) if single else (mu, sigma, cross)
