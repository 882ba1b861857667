"""Moment-matched propagation of a Gaussian state through policy and dynamics GP.

The maths: ``docs/design.md``, "The policy and its search".

One step, for ``s_t ~ N(μ_t, Σ_t)``:

1. augment the angles with sin/cos (exact moments, :func:`~fleet_rl.pilco.transforms.trig_moments`);
2. action moments from the RBF policy and squashing, with their cross-covariance with the state
   (for a policy with ``noisy_input``, from the state with half the GP's noise variances added, as
   pilco-matlab's ``propagate.m`` does);
3. the joint Gaussian of the GP input ``x = [selected augmented dims, u]``;
4. moment matching through the GP of the chosen agent gives ``Δ``;
5. ``μ_{t+1} = μ_t + μ_Δ``, ``Σ_{t+1} = Σ_t + Σ_Δ + Cov[s, Δ] + Cov[s, Δ]^T``.

All cross-covariances are chained in PILCO's ``S^{-1} Cov`` form inside a growing joint Gaussian
(:class:`_Joint`), as pilco-matlab's ``propagate.m`` does. The expected return is
``V = Σ_{t=1..H} E[R(s_t)]`` with the saturating reward of the pole tip, an exact function of the
augmented state.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass, field

import torch
import torch.utils.checkpoint

from fleet_rl._checks import as_float64, brief, gaussian_input, integer, positive
from fleet_rl.models.moments import (
    MomentMatchingError,
    PredictiveTerms,
    check_info,
    mark_batch_dynamic,
    moment_match_ex,
    prepare,
    repeat_prepared,
)
from fleet_rl.pilco.policy import PolicyBatch
from fleet_rl.pilco.reward import DEFAULT_WIDTH, REWARD_FORMS, expected_saturating_reward, upright_state
from fleet_rl.pilco.transforms import trig_moments

__all__ = [
    "TaskSpec",
    "rollout",
    "check_compiler",
    "augment_state",
    "RolloutError",
]

RECOMPUTE_N = 1000  # from this many GP points on, rollouts recompute each step in the backward pass


class RolloutError(MomentMatchingError):
    """A NaN or inf appeared in a rollout (raised instead of feeding the optimiser)."""


@dataclass
class TaskSpec:
    """How a control task's state maps to GP inputs, policy inputs and reward.

    The augmented state is ``[s (S dims), sin s_a1, cos s_a1, sin s_a2, ...]`` for the angle dims
    ``angles``.

    Attributes:
        state_dim: ``S``.
        angles: indices of angle dims.
        gp_inputs: indices into the augmented state fed to the GP (the action is appended).
        policy_inputs: indices into the augmented state fed to the policy.
        tip: ``[P, S + 2 * len(angles)]`` linear map from the augmented state to the rewarded
            position (the pole tip, ``P = 2``; or the state itself for ``reward_form="state"``).
        target: ``[P]`` its target.
        u_max: action bound.
        reward_width: ``w`` of the saturating reward.
        start_mean, start_cov: ``[S]``, ``[S, S]`` start-state distribution.

    Raises:
        ValueError: (one line) an index out of range, a bound or width that is not positive and
            finite, shapes that do not match, or a start covariance that is not symmetric PSD.
    """

    state_dim: int
    angles: tuple[int, ...]
    gp_inputs: tuple[int, ...]
    policy_inputs: tuple[int, ...]
    tip: torch.Tensor
    target: torch.Tensor
    u_max: float
    reward_width: float = DEFAULT_WIDTH
    start_mean: torch.Tensor = field(default=None)
    start_cov: torch.Tensor = field(default=None)

    def __post_init__(self):
        s = self.state_dim = integer(self.state_dim, "state_dim", minimum=1)
        self.angles = _indices(self.angles, "angles", s, empty=True)
        aug = self.aug_dim
        self.gp_inputs = _indices(self.gp_inputs, "gp_inputs", aug)
        self.policy_inputs = _indices(self.policy_inputs, "policy_inputs", aug)
        self.u_max = positive(self.u_max, "u_max")
        self.reward_width = positive(self.reward_width, "reward_width")
        if self.start_mean is None:
            self.start_mean = torch.zeros(s, dtype=torch.float64)
        if self.start_cov is None:
            self.start_cov = 0.01 * torch.eye(s, dtype=torch.float64)
        self.tip = as_float64(self.tip, "tip", ndim=2)
        self.target = as_float64(self.target, "target", ndim=1)
        if self.tip.shape[1] != aug or self.target.shape != self.tip.shape[:1]:
            raise ValueError(
                f"tip must be [P, {aug}] and target [P], got {tuple(self.tip.shape)}, {tuple(self.target.shape)}"
            )
        mean, cov = self.start_mean, self.start_cov
        if not (isinstance(mean, torch.Tensor) and isinstance(cov, torch.Tensor)):
            raise ValueError(f"start_mean and start_cov must be tensors, got {brief(mean)}, {brief(cov)}")
        if not (mean.is_floating_point() and cov.is_floating_point()):
            raise ValueError(f"start_mean and start_cov must be floating-point, got {mean.dtype}, {cov.dtype}")
        if mean.shape != (s,) or cov.shape != (s, s):
            raise ValueError(
                f"start_mean must be [{s}] and start_cov [{s}, {s}], got {tuple(mean.shape)}, {tuple(cov.shape)}"
            )
        gaussian_input(mean[None], cov[None], "start_cov")

    def to(self, device: torch.device | str) -> TaskSpec:
        """The same task with its tensors on ``device``."""
        moved = copy.copy(self)  # not dataclasses.replace: the fields were checked when it was built
        for f in ("tip", "target", "start_mean", "start_cov"):
            setattr(moved, f, getattr(self, f).to(device))
        return moved

    @property
    def aug_dim(self) -> int:
        return self.state_dim + 2 * len(self.angles)

    @classmethod
    def pendulum(
        cls, length: float = 1.0, u_max: float = 2.5, reward_width: float = DEFAULT_WIDTH, reward_form: str = "tip"
    ) -> TaskSpec:
        """State ``[θ, θ̇]``; GP and policy see ``[θ̇, sin θ, cos θ]``; tip ``(l sin θ, -l cos θ)``."""
        length = positive(length, "length")
        tip = torch.tensor([[0.0, 0.0, length, 0.0], [0.0, 0.0, 0.0, -length]])
        proj, target = _reward_map(reward_form, 2, 4, tip, torch.tensor([0.0, length]))
        return cls(2, (0,), (1, 2, 3), (1, 2, 3), proj, target, u_max, reward_width)

    @classmethod
    def cartpole(
        cls, length: float = 0.5, u_max: float = 10.0, reward_width: float = DEFAULT_WIDTH, reward_form: str = "tip"
    ) -> TaskSpec:
        """State ``[x, ẋ, θ, θ̇]``; GP and policy see ``[x, ẋ, θ̇, sin θ, cos θ]``; tip ``(x + l sin θ, -l cos θ)``."""
        length = positive(length, "length")
        tip = torch.tensor([[1.0, 0.0, 0.0, 0.0, length, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, -length]])
        proj, target = _reward_map(reward_form, 4, 6, tip, torch.tensor([0.0, length]))
        return cls(4, (2,), (0, 1, 3, 4, 5), (0, 1, 3, 4, 5), proj, target, u_max, reward_width)


def _indices(values, name: str, bound: int, empty: bool = False) -> tuple[int, ...]:
    """``values`` as a tuple of distinct ints in ``[0, bound)`` (non-empty unless ``empty``)."""
    try:
        out = tuple(integer(v, name) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of integer indices, got {brief(values)}") from None
    if (not out and not empty) or len(set(out)) != len(out) or any(not 0 <= v < bound for v in out):
        raise ValueError(f"{name} must be distinct indices in [0, {bound}), got {brief(values)}")
    return out


def _reward_map(form: str, state_dim: int, aug_dim: int, tip: torch.Tensor, tip_target: torch.Tensor):
    """``(projection [P, aug], target [P])`` of the reward: the pole tip, or the state itself."""
    if form == "tip":
        return tip, tip_target
    if form != "state":
        raise ValueError(f"reward_form must be one of {REWARD_FORMS}, got {form!r}")
    proj = torch.eye(state_dim, aug_dim, dtype=torch.float64)
    return proj, torch.as_tensor(upright_state(state_dim), dtype=torch.float64)


def augment_state(s: torch.Tensor, angles: tuple[int, ...]) -> torch.Tensor:
    """Deterministic augmentation ``[..., S] -> [..., S + 2 len(angles)]``."""
    parts = [s]
    for a in angles:
        parts += [torch.sin(s[..., a : a + 1]), torch.cos(s[..., a : a + 1])]
    return torch.cat(parts, -1)


def _index(idx) -> tuple[tuple[int, int], ...]:
    """Dims (a sequence of indices) as runs ``((start, stop), ...)`` of consecutive ones."""
    runs: list[list[int]] = []
    for i in idx:
        if runs and runs[-1][1] == i:
            runs[-1][1] = i + 1
        else:
            runs.append([i, i + 1])
    return tuple((a, b) for a, b in runs)


def _take(x: torch.Tensor, runs: tuple[tuple[int, int], ...], dim: int) -> torch.Tensor:
    """``x`` at the dims ``runs`` (:func:`_index`) along ``dim``: slices, concatenated.

    Slices rather than an index list: the same values, and a backward pass without a
    scatter-add (what torch 2.13's inductor miscompiled on CPU in one case, see
    :func:`fleet_rl.models.moments._first_of_pairs`).
    """
    parts = [x.narrow(dim, a, b - a) for a, b in runs]
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim)


class _Joint:
    """Growing joint Gaussian ``N(mean [B, N], cov [B, N, N])`` over derived variables.

    Dims are given as runs of consecutive indices (:func:`_index`).
    """

    def __init__(self, mean: torch.Tensor, cov: torch.Tensor):
        self.mean, self.cov = mean, cov

    def append(self, idx, mean, cov, v) -> None:
        """Append outputs with moments ``mean [B, K]``, ``cov [B, K, K]`` of a map of dims ``idx``,
        whose ``v = S_in^{-1} Cov[in, out]`` is ``[B, |idx|, K]``."""
        cross = _take(self.cov, idx, -1) @ v  # [B, N, K]
        top = torch.cat([self.cov, cross], -1)
        bottom = torch.cat([cross.mT, cov], -1)
        self.mean = torch.cat([self.mean, mean], -1)
        self.cov = torch.cat([top, bottom], -2)

    def marginal(self, idx):
        return _take(self.mean, idx, -1), _take(_take(self.cov, idx, -2), idx, -1)


def _augment(spec: TaskSpec, mean, cov) -> _Joint:
    joint = _Joint(mean, cov)
    for a in spec.angles:
        m, s, v = trig_moments(mean, cov, a)  # uses the state marginal only
        joint.append(((0, spec.state_dim),), m, s, v)
    return joint


def _policy_input_noise(policy, gp, spec: TaskSpec) -> torch.Tensor | None:
    """``[B', S, S]`` covariance added to the state the policy sees: half the GP's noise variances, or ``None``."""
    if not getattr(policy, "noisy_input", False):
        return None
    nv = gp.terms.noise_var  # [B', S]
    if nv is None or nv.shape[1:] != (spec.state_dim,):
        got = None if nv is None else tuple(nv.shape[1:])
        raise ValueError(f"a noisy-input policy needs the GP's {spec.state_dim} noise variances, got shape {got}")
    return torch.diag_embed(0.5 * nv)


def _bad_outputs(mean: torch.Tensor, cov: torch.Tensor) -> list[int]:
    """State dimensions whose mean ``[B, S]`` or covariance ``[B, S, S]`` entries are not finite."""
    bad = ~torch.isfinite(mean).all(0) | ~torch.isfinite(cov).all(0).all(0)
    return bad.nonzero().flatten().tolist()


def _failure(step: int, mean: torch.Tensor, cov: torch.Tensor, what: str, err: Exception) -> RolloutError:
    """A :class:`RolloutError` naming where the rollout broke: the first non-finite state, a state
    covariance ``[B, S, S]`` that a GP step left indefinite, or ``what``."""
    outs = _bad_outputs(mean, cov)
    if outs:
        return RolloutError(f"non-finite state distribution after rollout step {step - 1}: GP output(s) {outs}")
    if step > 0:
        with torch.no_grad():
            eig = torch.linalg.eigvalsh(0.5 * (cov + cov.mT))  # [B, S]
            low, scale = eig.amin(), eig.abs().amax()
            negative = (torch.diagonal(cov, dim1=-2, dim2=-1) < 0).any(0).nonzero().flatten().tolist()
        if low < -1e-10 * scale:  # beyond the rounding of the covariance update
            return RolloutError(
                f"{what} at rollout step {step}: {err}; the state covariance after step {step - 1} is "
                f"indefinite (smallest eigenvalue {low.item():.3g}; negative variance of GP output(s) "
                f"{negative}): the dynamics GP's moment matching lost its digits (an ill-conditioned "
                "model; with FITC, a larger model.inducing_jitter)"
            )
    return RolloutError(f"{what} at rollout step {step}: {err}")


def _expected_reward(spec: TaskSpec, joint: _Joint) -> torch.Tensor:
    """``E[R(s)] [B]`` of the augmented state ``joint``."""
    pm = joint.mean @ spec.tip.T
    pc = spec.tip @ joint.cov @ spec.tip.T
    return expected_saturating_reward(pm, pc, spec.target, spec.reward_width)


def _advance(
    policy, gp, pol_prep, spec: TaskSpec, input_noise, mean: torch.Tensor, cov: torch.Tensor, reward: bool = True
):
    """One rollout step from ``s_t ~ N(mean [B, S], cov [B, S, S])``, with no check on the data.

    Returns:
        ``(E[R(s_t)] [B] or None without reward, mean [B, S] and cov [B, S, S] of s_{t+1},
        policy_info [B], gp_info [B])``; the ``info`` are non-zero where the policy's or the GP's
        input covariance was not positive semi-definite (then the other outputs are meaningless).
        No Python branch depends on a tensor's value, so :func:`torch.compile` captures the step
        as one graph (``fullgraph=True``).
    """
    joint = _augment(spec, mean, cov)
    r = _expected_reward(spec, joint) if reward else None
    seen = joint if input_noise is None else _augment(spec, mean, cov + input_noise)
    pol_idx = _index(spec.policy_inputs)
    # with input noise, uv = S_noisy^{-1} Cov_noisy[in, u], appended to the latent joint
    um, us, uv, pol_info = policy.moments_ex(*seen.marginal(pol_idx), pol_prep)
    joint.append(pol_idx, um, us, uv)
    u_idx = list(range(joint.mean.shape[-1] - um.shape[-1], joint.mean.shape[-1]))
    x_idx = _index(list(spec.gp_inputs) + u_idx)
    xm, xs = joint.marginal(x_idx)
    dm, ds, dv, gp_info = moment_match_ex(gp, xm, xs)
    cross = _take(joint.cov[:, : spec.state_dim], x_idx, -1) @ dv  # Cov[s, Δ]  [B, S, E]
    cov = cov + ds + cross + cross.mT
    return r, mean + dm, 0.5 * (cov + cov.mT), pol_info, gp_info


_COMPILED_ADVANCE = None


def compiled_advance():
    """:func:`_advance` through :func:`torch.compile`, built on first use.

    Only the number of GP points is a dynamic size (:func:`_mark_points_dynamic`), from the
    first call on, so that one kernel serves every ``n``: a run that resumes at a later episode
    computes with the same code as an uninterrupted one. The other sizes (state, action, pairs,
    policy basis functions) are fixed per task and compiled as constants.
    """
    global _COMPILED_ADVANCE
    if _COMPILED_ADVANCE is None:
        # inductor's own deprecation notice, printed while it compiles; nothing for our users to act on
        warnings.filterwarnings("ignore", message="`torch._prims_common.check` is deprecated", category=FutureWarning)
        _COMPILED_ADVANCE = torch.compile(_advance, dynamic=False, fullgraph=True)
    return _COMPILED_ADVANCE


def check_compiler() -> None:
    """Raise a one-line ``ValueError`` if the C++ compiler that :func:`compiled_advance` needs is missing.

    (torch.compile's CPU backend, inductor, compiles its kernels with ``g++`` or ``$CXX``.)
    """
    from torch._inductor.cpp_builder import get_cpp_compiler

    try:
        get_cpp_compiler()
    except Exception as err:  # inductor's InvalidCxxCompiler, or a failing version probe
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(
            f"optim.compile=true needs a C++ compiler for torch.compile ({first}); set CXX or pass optim.compile=false"
        ) from None


def _terms_of(prep) -> list[torch.Tensor]:
    t_ = prep.terms
    return [x for x in (t_.inputs, t_.beta, t_.lengthscales, t_.signal_var) if x is not None]


def _mark_points_dynamic(gp) -> None:
    """Mark the GP-point dimension ``n`` of a prepared GP's tensors as dynamic for :func:`torch.compile`."""
    t_ = gp.terms
    torch._dynamo.mark_dynamic(t_.inputs, 1)
    for x in (t_.beta, gp.beta_a, gp.beta_b):
        torch._dynamo.mark_dynamic(x, 2)
    if t_.k_inv is not None:
        torch._dynamo.mark_dynamic(t_.k_inv, 2)
        torch._dynamo.mark_dynamic(t_.k_inv, 3)


def rollout(
    policy,
    gp: PredictiveTerms,
    spec: TaskSpec,
    horizon: int,
    start_mean: torch.Tensor | None = None,
    start_cov: torch.Tensor | None = None,
    recompute: bool | None = None,
    compile: bool = False,
):
    """Propagate the start distribution for ``horizon`` steps and return the expected rewards.

    Args:
        policy: an :class:`~fleet_rl.pilco.policy.RBFPolicy`, or a
            :class:`~fleet_rl.pilco.policy.PolicyBatch` of ``B`` policies (anything with
            ``moments_ex`` and ``prepared``).
        gp: the dynamics GP's :class:`PredictiveTerms` for the agent the policy is optimised
            through, or ``B`` GPs' (:func:`~fleet_rl.models.moments.stack_terms`): ``B``
            independent problems in one rollout, problem ``b`` starting from the ``b``-th start
            distribution (default: the spec's, for every problem). Every problem's result does
            not depend on the others in the batch, bit for bit (``tests/test_lockstep.py``).
        spec: the task.
        horizon: ``H`` steps.
        start_mean, start_cov: ``[B, S]``, ``[B, S, S]`` (default: the spec's, ``B = 1``).
        recompute: keep only each step's inputs for the backward pass and recompute the step's
            intermediates there (``torch.utils.checkpoint``): memory ``O(n P D)`` for the
            ``[P, n, D]`` tensors of one step instead of ``O(H n P D)``, for about one more
            forward pass. Default: when the GP has at least ``RECOMPUTE_N`` points (the exact path
            at large ``n``). The results are the same either way.
        compile: run the steps whose state carries gradients (``t >= 1`` when the policy's
            parameters require them) through :func:`compiled_advance` (:func:`torch.compile`):
            the same formulas with the step's few hundred small operations fused into a few
            kernels, forward and backward. The batch size is a dynamic size of the one compiled
            graph, and a single problem runs as the first of two copies, so that, as eagerly, a
            problem gets the same bits in any batch and alone. The first such call in a process
            compiles (tens of seconds; ``docs/benchmarks.md``). The results agree with the eager
            step to rounding, not bit for bit: about 1e-15 relative for a well-conditioned GP, but
            where the prior variance cancels against the trace term (e.g. a fitted GP with a signal
            variance of order 1e3) both carry about 1e-7 relative rounding error in ``Σ_Δ`` and
            differ at that level. Rollouts without autograd stay eager.

    Returns:
        ``(rewards [B, H], means [B, H + 1, S], covs [B, H + 1, S, S])``; ``rewards[:, t]`` is
        ``E[R(s_{t+1})]``.

    Raises:
        RolloutError: naming the step and entry where a NaN or inf appeared.
    """
    horizon = integer(horizon, "horizon", minimum=1)
    gp = prepare(gp)
    pol_prep = policy.prepared()
    problems = max(gp.batch, pol_prep.batch)
    mean = (spec.start_mean if start_mean is None else start_mean).reshape(-1, spec.state_dim)
    cov = (spec.start_cov if start_cov is None else start_cov).reshape(-1, spec.state_dim, spec.state_dim)
    compiled = compile and torch.is_grad_enabled() and any(p.requires_grad for p in _terms_of(pol_prep))
    padded = compiled and problems == 1 and mean.shape[0] == 1
    if compiled and not isinstance(policy, PolicyBatch):  # one type of policy object in the one graph
        policy = PolicyBatch([policy])
    if padded:  # one problem runs as the first of two, so that every batch size shares one graph
        gp, pol_prep, problems = repeat_prepared(gp, 2), repeat_prepared(pol_prep, 2), 2
        mean, cov = torch.cat([mean, mean]), torch.cat([cov, cov])
    if mean.shape[0] == 1 and problems > 1:  # the spec's start distribution for every problem
        mean, cov = mean.expand(problems, -1).contiguous(), cov.expand(problems, -1, -1).contiguous()
    if {gp.batch, pol_prep.batch} - {1, mean.shape[0]}:
        raise ValueError(
            f"{gp.batch} GPs and {pol_prep.batch} policies for {mean.shape[0]} start distributions "
            "(each must be 1 or the number of start distributions)"
        )
    input_noise = _policy_input_noise(policy, gp, spec)
    if compiled:
        _mark_points_dynamic(gp)
        if problems > 1:
            for prep in (gp, pol_prep):
                if prep.batch > 1:
                    mark_batch_dynamic(prep)
            if input_noise is not None and input_noise.shape[0] > 1:
                torch._dynamo.mark_dynamic(input_noise, 0)
    if recompute is None:
        recompute = gp.terms.inputs.shape[1] >= RECOMPUTE_N
    means, covs, rewards = [mean], [cov], []
    for t in range(horizon):
        args = (policy, gp, pol_prep, spec, input_noise, mean, cov, t > 0)  # no reward of the start state
        # compiled only where the state carries gradients (t >= 1 of a policy-gradient rollout):
        # one graph per process, not also one for the start state and one without autograd
        advance = _advance
        if compiled and mean.requires_grad:
            advance = compiled_advance()
            if problems > 1:
                torch._dynamo.mark_dynamic(mean, 0)
                torch._dynamo.mark_dynamic(cov, 0)
        if recompute and torch.is_grad_enabled():
            r, next_mean, next_cov, pol_info, gp_info = torch.utils.checkpoint.checkpoint(
                advance, *args, use_reentrant=False
            )
        else:
            r, next_mean, next_cov, pol_info, gp_info = advance(*args)
        for info, what in ((pol_info, "policy input"), (gp_info, "GP input")):
            try:
                check_info(info, "input covariance")
            except MomentMatchingError as err:
                raise _failure(t, mean, cov, what, err) from None
        if t > 0:
            rewards.append(r)
        mean, cov = next_mean, next_cov
        means.append(mean)
        covs.append(cov)
    rewards.append(_expected_reward(spec, _augment(spec, mean, cov)))
    rewards, means, covs = torch.stack(rewards, -1), torch.stack(means, 1), torch.stack(covs, 1)
    if padded:
        rewards, means, covs = rewards[:1], means[:1], covs[:1]
    # a NaN propagates forward, so one check at the end finds it; then name the first bad step
    if not (torch.isfinite(rewards).all() and torch.isfinite(covs).all() and torch.isfinite(means).all()):
        for k in range(1, horizon + 1):
            if _bad_outputs(means[:, k], covs[:, k]):
                raise _failure(k, means[:, k], covs[:, k], "", FloatingPointError())
        raise RolloutError("non-finite expected reward in the rollout")
    return rewards, means, covs
