"""Cart-pole swing-up: a uniform pole on a cart that a horizontal force pushes along an unbounded rail.

State ``[x, ẋ, θ, θ̇]`` (θ = 0 hanging down, θ = π upright, not wrapped), action ``[u]`` the force
on the cart, ``|u| <= max_force``. Cart mass ``M``, pole mass ``m``, pole length ``l`` (centre of
mass at ``l/2``, inertia ``m l²/3`` about the pivot), viscous cart friction ``b``:

.. math::

    \\ddot x = \\frac{2 m l \\dot\\theta^2 \\sin\\theta + 3 m g \\sin\\theta\\cos\\theta + 4 u - 4 b \\dot x}
                    {4 (M + m) - 3 m \\cos^2\\theta}

    \\ddot\\theta = \\frac{-3 m l \\dot\\theta^2 \\sin\\theta\\cos\\theta - 6 (M + m) g \\sin\\theta
                         - 6 (u - b \\dot x) \\cos\\theta}{4 l (M + m) - 3 m l \\cos^2\\theta}

These are the Euler-Lagrange equations of the Lagrangian ``T − V`` with

.. math::

    T = \\tfrac12 (M + m) \\dot x^2 + \\tfrac12 m l \\dot x \\dot\\theta \\cos\\theta + \\tfrac16 m l^2 \\dot\\theta^2,
    \\qquad V = -\\tfrac12 m g l \\cos\\theta,

so ``E = T + V`` is conserved when ``b = 0`` and ``u = 0``. The reward is the saturating reward of
the tip ``(x + l sin θ, −l cos θ)`` with target ``(0, l)``: pole upright above the start position.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here),
    §5.2 and Table 1.
"""

from __future__ import annotations

import numpy as np

from fleet_rl._checks import non_negative, positive
from fleet_rl.envs.base import SwingUpEnv
from fleet_rl.pilco.reward import DEFAULT_WIDTH

__all__ = ["CartPoleSwingUpEnv"]


class CartPoleSwingUpEnv(SwingUpEnv):
    """``fleet_rl/CartPoleSwingUp-v0``: observations ``[4]`` float64, actions ``[1]`` in ``[-max_force, max_force]``.

    Args:
        pole_length: ``l`` (m); pole_mass: ``m`` (kg); cart_mass: ``M`` (kg).
        friction: cart friction ``b`` >= 0 (N s/m); max_force: action bound (N).
        dt: control interval (s); gravity: ``g`` (m/s²).
        noise_std: std of the Gaussian measurement noise on observations (0: none).
        reward_width: width ``w`` of the saturating reward.
        reward_form: ``"tip"`` (pole-tip position, the default) or ``"state"`` (the literal state).
        substeps: RK4 steps per ``dt``.
        actuation: gain of the applied action (the plant receives ``actuation * u``; ``-1``
            reverses it, as for a fleet member wired the other way round); non-zero.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    state_dim = 4
    has_cart = True
    figsize = (6.0, 3.0)

    def __init__(
        self,
        pole_length: float = 0.5,
        pole_mass: float = 0.5,
        cart_mass: float = 0.5,
        friction: float = 0.1,
        max_force: float = 10.0,
        dt: float = 0.1,
        gravity: float = 9.82,
        noise_std: float = 0.01,
        reward_width: float = DEFAULT_WIDTH,
        reward_form: str = "tip",
        substeps: int = 50,
        render_mode: str | None = None,
        actuation: float = 1.0,
    ):
        self.pole_length = positive(pole_length, "pole_length")
        self.pole_mass = positive(pole_mass, "pole_mass")
        self.cart_mass = positive(cart_mass, "cart_mass")
        self.friction = non_negative(friction, "friction")
        self.length = self.pole_length
        self._setup(
            max_action=max_force,
            max_action_name="max_force",
            dt=dt,
            gravity=gravity,
            noise_std=noise_std,
            reward_width=reward_width,
            reward_form=reward_form,
            substeps=substeps,
            render_mode=render_mode,
            actuation=actuation,
        )
        self.max_force = self.max_action

    def dynamics(self, state, action) -> np.ndarray:
        """``[ẋ, ẍ, θ̇, θ̈]`` of ``state = [x, ẋ, θ, θ̇]`` under force ``action`` (``[1]`` or scalar); no clipping."""
        dx, theta, dtheta = state[1], state[2], state[3]
        u = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        M, m, l, b, g = self.cart_mass, self.pole_mass, self.pole_length, self.friction, self.gravity
        s, c = np.sin(theta), np.cos(theta)
        den = 4.0 * (M + m) - 3.0 * m * c * c
        ddx = (2.0 * m * l * dtheta**2 * s + 3.0 * m * g * s * c + 4.0 * u - 4.0 * b * dx) / den
        ddtheta = (-3.0 * m * l * dtheta**2 * s * c - 6.0 * (M + m) * g * s - 6.0 * (u - b * dx) * c) / (l * den)
        return np.array([dx, ddx, dtheta, ddtheta])

    def energy(self, state) -> float:
        """``½(M+m) ẋ² + ½ m l ẋ θ̇ cos θ + ⅙ m l² θ̇² − ½ m g l cos θ`` of ``state = [x, ẋ, θ, θ̇]``."""
        dx, theta, dtheta = state[1], state[2], state[3]
        M, m, l, g = self.cart_mass, self.pole_mass, self.pole_length, self.gravity
        c = np.cos(theta)
        kinetic = 0.5 * (M + m) * dx**2 + 0.5 * m * l * dx * dtheta * c + m * l * l * dtheta**2 / 6.0
        return float(kinetic - 0.5 * m * g * l * c)

    # ----------------------------------------------------------------- rendering
    def _init_draw(self, ax) -> dict:
        from matplotlib.patches import Rectangle

        self._half_span = max(2.0, 3.0 * self.pole_length)
        ax.set_ylim(-0.5 * self._half_span, 0.5 * self._half_span)
        ax.set_aspect("equal")
        ax.set_axis_off()
        (rail,) = ax.plot([-1e3, 1e3], [0.0, 0.0], color="gray", linewidth=2)
        (target,) = ax.plot([0.0], [self.pole_length], marker="x", color="tab:green", markersize=10)
        self._cart_w, self._cart_h = 0.4, 0.2
        cart = Rectangle((0.0, 0.0), self._cart_w, self._cart_h, facecolor="tab:orange", edgecolor="black")
        ax.add_patch(cart)
        (pole,) = ax.plot([], [], color="tab:blue", linewidth=5, solid_capstyle="round")
        return {"rail": rail, "target": target, "cart": cart, "pole": pole}

    def _draw(self, ax, artists, state) -> None:
        x = float(state[0])
        span = self._half_span
        # the rail is unbounded: keep the view fixed around the start until the cart leaves it
        centre = 0.0 if abs(x) < span - 0.5 else x
        ax.set_xlim(centre - span, centre + span)
        artists["cart"].set_xy((x - self._cart_w / 2, -self._cart_h / 2))
        tip = self.pole_tip(state)
        artists["pole"].set_data([x, tip[0]], [0.0, tip[1]])
