"""Moment-matched propagation of a Gaussian state through policy and dynamics GP (design.md §4).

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

from dataclasses import dataclass, field

import torch
import torch.utils.checkpoint

from fleet_rl.models.moments import MomentMatchingError, PredictiveTerms, moment_match, prepare
from fleet_rl.pilco.reward import DEFAULT_WIDTH, REWARD_FORMS, expected_saturating_reward, upright_state
from fleet_rl.pilco.transforms import trig_moments

__all__ = ["TaskSpec", "rollout", "augment_state", "RolloutError", "RECOMPUTE_N"]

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
        s = self.state_dim
        if self.start_mean is None:
            self.start_mean = torch.zeros(s, dtype=torch.float64)
        if self.start_cov is None:
            self.start_cov = 0.01 * torch.eye(s, dtype=torch.float64)
        self.tip = torch.as_tensor(self.tip, dtype=torch.float64)
        self.target = torch.as_tensor(self.target, dtype=torch.float64)

    @property
    def aug_dim(self) -> int:
        return self.state_dim + 2 * len(self.angles)

    @classmethod
    def pendulum(
        cls, length: float = 1.0, u_max: float = 2.5, reward_width: float = DEFAULT_WIDTH, reward_form: str = "tip"
    ) -> TaskSpec:
        """State ``[θ, θ̇]``; GP and policy see ``[θ̇, sin θ, cos θ]``; tip ``(l sin θ, -l cos θ)``."""
        tip = torch.tensor([[0.0, 0.0, length, 0.0], [0.0, 0.0, 0.0, -length]])
        proj, target = _reward_map(reward_form, 2, 4, tip, torch.tensor([0.0, length]))
        return cls(2, (0,), (1, 2, 3), (1, 2, 3), proj, target, u_max, reward_width)

    @classmethod
    def cartpole(
        cls, length: float = 0.5, u_max: float = 10.0, reward_width: float = DEFAULT_WIDTH, reward_form: str = "tip"
    ) -> TaskSpec:
        """State ``[x, ẋ, θ, θ̇]``; GP and policy see ``[x, ẋ, θ̇, sin θ, cos θ]``; tip ``(x + l sin θ, -l cos θ)``."""
        tip = torch.tensor([[1.0, 0.0, 0.0, 0.0, length, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, -length]])
        proj, target = _reward_map(reward_form, 4, 6, tip, torch.tensor([0.0, length]))
        return cls(4, (2,), (0, 1, 3, 4, 5), (0, 1, 3, 4, 5), proj, target, u_max, reward_width)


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


def _index(idx):
    """A contiguous ascending list of dims as a ``slice`` (a view, cheaper to differentiate); else the list."""
    idx = list(idx)
    if idx and idx == list(range(idx[0], idx[0] + len(idx))):
        return slice(idx[0], idx[0] + len(idx))
    return idx


class _Joint:
    """Growing joint Gaussian ``N(mean [B, N], cov [B, N, N])`` over derived variables.

    Dims are given as lists of indices or slices (:func:`_index`).
    """

    def __init__(self, mean: torch.Tensor, cov: torch.Tensor):
        self.mean, self.cov = mean, cov

    def append(self, idx, mean, cov, v) -> None:
        """Append outputs with moments ``mean [B, K]``, ``cov [B, K, K]`` of a map of dims ``idx``,
        whose ``v = S_in^{-1} Cov[in, out]`` is ``[B, |idx|, K]``."""
        cross = self.cov[:, :, idx] @ v  # [B, N, K]
        top = torch.cat([self.cov, cross], -1)
        bottom = torch.cat([cross.mT, cov], -1)
        self.mean = torch.cat([self.mean, mean], -1)
        self.cov = torch.cat([top, bottom], -2)

    def marginal(self, idx):
        return self.mean[:, idx], self.cov[:, idx][:, :, idx]


def _augment(spec: TaskSpec, mean, cov) -> _Joint:
    joint = _Joint(mean, cov)
    for a in spec.angles:
        m, s, v = trig_moments(mean, cov, a)  # uses the state marginal only
        joint.append(slice(0, spec.state_dim), m, s, v)
    return joint


def _policy_input_noise(policy, gp, spec: TaskSpec) -> torch.Tensor | None:
    """``[S, S]`` covariance added to the state the policy sees: half the GP's noise variances, or ``None``."""
    if not getattr(policy, "noisy_input", False):
        return None
    nv = gp.terms.noise_var
    if nv is None or nv.shape != (spec.state_dim,):
        got = None if nv is None else tuple(nv.shape)
        raise ValueError(f"a noisy-input policy needs the GP's {spec.state_dim} noise variances, got shape {got}")
    return torch.diag(0.5 * nv)


def _bad_outputs(mean: torch.Tensor, cov: torch.Tensor) -> list[int]:
    """State dimensions whose mean ``[B, S]`` or covariance ``[B, S, S]`` entries are not finite."""
    bad = ~torch.isfinite(mean).all(0) | ~torch.isfinite(cov).all(0).all(0)
    return bad.nonzero().flatten().tolist()


def _failure(step: int, mean: torch.Tensor, cov: torch.Tensor, what: str, err: Exception) -> RolloutError:
    """A :class:`RolloutError` naming where the rollout broke: the first non-finite state, or ``what``."""
    outs = _bad_outputs(mean, cov)
    if outs:
        return RolloutError(f"non-finite state distribution after rollout step {step - 1}: GP output(s) {outs}")
    return RolloutError(f"{what} at rollout step {step}: {err}")


def rollout(
    policy,
    gp: PredictiveTerms,
    spec: TaskSpec,
    horizon: int,
    start_mean: torch.Tensor | None = None,
    start_cov: torch.Tensor | None = None,
    recompute: bool | None = None,
):
    """Propagate the start distribution for ``horizon`` steps and return the expected rewards.

    Args:
        policy: an :class:`~fleet_rl.pilco.policy.RBFPolicy` (anything with ``moments``).
        gp: the dynamics GP's :class:`PredictiveTerms` for the agent the policy is optimised through.
        spec: the task.
        horizon: ``H`` steps.
        start_mean, start_cov: ``[B, S]``, ``[B, S, S]`` (default: the spec's, ``B = 1``).
        recompute: keep only each step's inputs for the backward pass and recompute the step's
            intermediates there (``torch.utils.checkpoint``): memory ``O(n P D)`` for the
            ``[P, n, D]`` tensors of one step instead of ``O(H n P D)``, for about one more
            forward pass. Default: when the GP has at least ``RECOMPUTE_N`` points (the exact path
            at large ``n``). The results are the same either way.

    Returns:
        ``(rewards [B, H], means [B, H + 1, S], covs [B, H + 1, S, S])``; ``rewards[:, t]`` is
        ``E[R(s_{t+1})]``.

    Raises:
        RolloutError: naming the step and entry where a NaN or inf appeared.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    mean = (spec.start_mean if start_mean is None else start_mean).reshape(-1, spec.state_dim)
    cov = (spec.start_cov if start_cov is None else start_cov).reshape(-1, spec.state_dim, spec.state_dim)
    s_idx = slice(0, spec.state_dim)
    gp_idx = list(spec.gp_inputs)
    pol_idx = _index(spec.policy_inputs)
    gp = prepare(gp)
    pol_prep = policy.prepared() if hasattr(policy, "prepared") else None
    input_noise = _policy_input_noise(policy, gp, spec)
    means, covs, rewards = [mean], [cov], []

    def step(t: int, mean: torch.Tensor, cov: torch.Tensor):
        """``(E[R(s_t)] or None at t = 0, mean and cov of s_{t+1} or None at t = H)``."""
        joint = _augment(spec, mean, cov)
        r = None
        if t > 0:
            pm = joint.mean @ spec.tip.T
            pc = spec.tip @ joint.cov @ spec.tip.T
            r = expected_saturating_reward(pm, pc, spec.target, spec.reward_width)
        if t == horizon:
            return r, None, None
        seen = joint if input_noise is None else _augment(spec, mean, cov + input_noise)
        try:
            # with input noise, uv = S_noisy^{-1} Cov_noisy[in, u], appended to the latent joint
            um, us, uv = policy.moments(*seen.marginal(pol_idx), pol_prep)
        except MomentMatchingError as err:
            raise _failure(t, mean, cov, "policy input", err) from None
        joint.append(pol_idx, um, us, uv)
        u_idx = list(range(joint.mean.shape[-1] - um.shape[-1], joint.mean.shape[-1]))
        x_idx = _index(gp_idx + u_idx)
        xm, xs = joint.marginal(x_idx)
        try:
            dm, ds, dv = moment_match(gp, xm, xs)
        except MomentMatchingError as err:
            raise _failure(t, mean, cov, "GP input", err) from None
        cross = joint.cov[:, s_idx][:, :, x_idx] @ dv  # Cov[s, Δ]  [B, S, E]
        cov = cov + ds + cross + cross.mT
        return r, mean + dm, 0.5 * (cov + cov.mT)

    if recompute is None:
        recompute = gp.terms.inputs.shape[0] >= RECOMPUTE_N
    for t in range(horizon + 1):
        if recompute and torch.is_grad_enabled() and t < horizon:
            r, mean, cov = torch.utils.checkpoint.checkpoint(step, t, mean, cov, use_reentrant=False)
        else:
            r, mean, cov = step(t, mean, cov)
        if r is not None:
            rewards.append(r)
        if t == horizon:
            break
        means.append(mean)
        covs.append(cov)
    rewards, means, covs = torch.stack(rewards, -1), torch.stack(means, 1), torch.stack(covs, 1)
    # a NaN propagates forward, so one check at the end finds it; then name the first bad step
    if not (torch.isfinite(rewards).all() and torch.isfinite(covs).all() and torch.isfinite(means).all()):
        for k in range(1, horizon + 1):
            if _bad_outputs(means[:, k], covs[:, k]):
                raise _failure(k, means[:, k], covs[:, k], "", FloatingPointError())
        raise RolloutError("non-finite expected reward in the rollout")
    return rewards, means, covs
