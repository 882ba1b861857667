"""Pendulum swing-up: a uniform pole of mass ``m`` and length ``l`` on a pivot, driven by a torque.

State ``[θ, θ̇]`` (θ = 0 hanging down, θ = π upright, not wrapped), action ``[u]`` the torque,
``|u| <= max_torque``. With viscous friction ``b`` at the pivot (centre of mass at ``l/2``, inertia
``m l² / 3`` about the pivot)

.. math::

    \\ddot\\theta = \\frac{u - b\\dot\\theta - m g l \\sin\\theta / 2}{m l^2 / 3},

and the mechanical energy ``E = ½ (m l²/3) θ̇² − m g (l/2) cos θ``. The reward is the saturating
reward of the tip ``(l sin θ, −l cos θ)`` with target ``(0, l)``.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here),
    §5.1: two agents with pole masses 1.0 and 1.5 kg.
"""

from __future__ import annotations

import numpy as np

from fleet_rl._checks import non_negative, positive
from fleet_rl.envs.base import SwingUpEnv
from fleet_rl.pilco.reward import DEFAULT_WIDTH

__all__ = ["PendulumSwingUpEnv"]


class PendulumSwingUpEnv(SwingUpEnv):
    """``fleet_rl/PendulumSwingUp-v0``: observations ``[2]`` float64, actions ``[1]`` in ``[-max_torque, max_torque]``.

    Args:
        mass: pole mass ``m`` (kg); length: pole length ``l`` (m); friction: pivot friction ``b`` >= 0.
        max_torque: action bound (N m).
        dt: control interval (s); gravity: ``g`` (m/s²).
        noise_std: std of the Gaussian measurement noise on observations (0: none).
        reward_width: width ``w`` of the saturating reward.
        reward_form: ``"tip"`` (pole-tip position, the default) or ``"state"`` (the literal state).
        substeps: RK4 steps per ``dt``.
        actuation: gain of the applied action (the plant receives ``actuation * u``; ``-1``
            reverses it, as for a fleet member wired the other way round); non-zero.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    state_dim = 2
    has_cart = False

    def __init__(
        self,
        mass: float = 1.0,
        length: float = 1.0,
        friction: float = 0.01,
        max_torque: float = 2.5,
        dt: float = 0.1,
        gravity: float = 9.82,
        noise_std: float = 0.01,
        reward_width: float = DEFAULT_WIDTH,
        reward_form: str = "tip",
        substeps: int = 50,
        render_mode: str | None = None,
        actuation: float = 1.0,
    ):
        self.mass = positive(mass, "mass")
        self.length = positive(length, "length")
        self.friction = non_negative(friction, "friction")
        self._setup(
            max_action=max_torque,
            max_action_name="max_torque",
            dt=dt,
            gravity=gravity,
            noise_std=noise_std,
            reward_width=reward_width,
            reward_form=reward_form,
            substeps=substeps,
            render_mode=render_mode,
            actuation=actuation,
        )
        self.max_torque = self.max_action

    def dynamics(self, state, action) -> np.ndarray:
        """``[θ̇, θ̈]`` of ``state = [θ, θ̇]`` under torque ``action`` (``[1]`` or scalar); no clipping."""
        theta, dtheta = state[0], state[1]
        u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        m, l, b, g = self.mass, self.length, self.friction, self.gravity
        ddtheta = (u - b * dtheta - m * g * l * np.sin(theta) / 2.0) / (m * l * l / 3.0)
        return np.array([dtheta, ddtheta])

    def energy(self, state) -> float:
        """``½ (m l²/3) θ̇² − m g (l/2) cos θ`` of ``state = [θ, θ̇]``."""
        theta, dtheta = state[0], state[1]
        m, l, g = self.mass, self.length, self.gravity
        return float(0.5 * (m * l * l / 3.0) * dtheta**2 - m * g * (l / 2.0) * np.cos(theta))

    # ----------------------------------------------------------------- rendering
    def _init_draw(self, ax) -> dict:
        r = 1.25 * self.length
        ax.set_xlim(-r, r)
        ax.set_ylim(-r, r)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.plot([0.0], [self.length], marker="x", color="tab:green", markersize=10)  # target
        (pole,) = ax.plot([], [], color="tab:blue", linewidth=6, solid_capstyle="round")
        (pivot,) = ax.plot([0.0], [0.0], marker="o", color="black", markersize=8)
        return {"pole": pole, "pivot": pivot}

    def _draw(self, ax, artists, state) -> None:
        tip = self.pole_tip(state)
        artists["pole"].set_data([0.0, tip[0]], [0.0, tip[1]])
