"""Shared logic of the swing-up environments: zero-order-hold RK4 integration, noise, reward, rendering.

A subclass supplies the physics (:meth:`SwingUpEnv.dynamics`), the pole-tip geometry and the
drawing; this base class does the rest of the gymnasium protocol:

* the true state ``s [S]`` is kept in ``self.state`` (float64, angles not wrapped);
* ``step(u)`` clips ``u [1]`` to the action bounds, holds it constant over ``dt`` and integrates
  ``ds/dt = dynamics(s, u)`` with ``substeps`` fixed steps of classical RK4;
* the observation is ``s + noise_std * eps`` with ``eps ~ N(0, I)`` drawn from ``self.np_random``
  (measurement noise only: it never enters the true state);
* the reward is the saturating reward of the *true* next state's pole tip
  (:mod:`fleet_rl.pilco.reward`); ``terminated`` is always ``False``, the time limit is the
  registered ``max_episode_steps``.

References:
    M. P. Deisenroth and C. E. Rasmussen. PILCO: a model-based and data-efficient approach to
    policy search. ICML 2011.
    Fleet Reinforcement Learning using Dependent Gaussian Processes (the paper reproduced here), §5.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fleet_rl._checks import finite_nonzero, non_negative, positive
from fleet_rl.pilco.reward import REWARD_FORMS, pole_tip, saturating_reward, tip_target, upright_state

__all__ = ["SwingUpEnv", "rk4_zoh"]


def rk4_zoh(f, state: np.ndarray, action: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """Integrate ``ds/dt = f(s, action)`` over ``dt`` with ``action`` held constant.

    Args:
        f: right-hand side ``f(state [S], action [1]) -> derivative [S]``.
        state: ``[S]`` start state.
        action: ``[1]`` action, held constant (zero-order hold).
        dt: interval length; substeps: number of equal RK4 steps.

    Returns:
        ``[S]`` state at the end of the interval.
    """
    h = dt / substeps
    s = np.array(state, dtype=np.float64)
    for _ in range(substeps):
        k1 = f(s, action)
        k2 = f(s + 0.5 * h * k1, action)
        k3 = f(s + 0.5 * h * k2, action)
        k4 = f(s + h * k3, action)
        s = s + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return s


class SwingUpEnv(gym.Env):
    """Base class of the pendulum and cart-pole swing-up environments.

    Subclasses set ``state_dim``, ``has_cart``, ``self.length`` (pole length used by the reward)
    and ``self.max_action``, then call :meth:`_setup`; they implement :meth:`dynamics`,
    :meth:`energy` and :meth:`_draw`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    state_dim: ClassVar[int]
    has_cart: ClassVar[bool]
    figsize: ClassVar[tuple[float, float]] = (4.0, 4.0)

    def _setup(
        self,
        *,
        max_action: float,
        max_action_name: str,
        dt: float,
        gravity: float,
        noise_std: float,
        reward_width: float,
        reward_form: str = "tip",
        substeps: int,
        render_mode: str | None,
        actuation: float = 1.0,
    ) -> None:
        """Validate the common parameters and build the spaces."""
        self.max_action = positive(max_action, max_action_name)
        self.dt = positive(dt, "dt")
        self.gravity = positive(gravity, "gravity")
        self.noise_std = non_negative(noise_std, "noise_std")
        self.reward_width = positive(reward_width, "reward_width")
        self.actuation = finite_nonzero(actuation, "actuation")
        if reward_form not in REWARD_FORMS:
            raise ValueError(f"reward_form must be one of {REWARD_FORMS}, got {reward_form!r}")
        self.reward_form = reward_form
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": max(1, round(1.0 / self.dt))}

        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.state_dim,), dtype=np.float64)
        self.action_space = spaces.Box(-self.max_action, self.max_action, shape=(1,), dtype=np.float64)
        self.target = tip_target(self.length)
        self.state = np.zeros(self.state_dim)
        self._last_action = 0.0
        self._fig = None

    # ----------------------------------------------------------------- physics (subclass)
    def dynamics(self, state: np.ndarray, action) -> np.ndarray:
        """Time derivative ``[S]`` of ``state [S]`` under the force/torque ``action [1]`` (or scalar)."""
        raise NotImplementedError

    def energy(self, state: np.ndarray) -> float:
        """Mechanical energy (kinetic + potential) of ``state [S]``; conserved without friction and action."""
        raise NotImplementedError

    # ----------------------------------------------------------------- helpers
    def pole_tip(self, state: np.ndarray) -> np.ndarray:
        """Pole-tip position ``[..., 2]`` of states ``[..., S]``."""
        return pole_tip(state, self.length, cart=self.has_cart)

    def reward(self, state: np.ndarray) -> float:
        """Saturating reward ``exp(-||p - p*||^2 / width^2)`` of the true state ``[S]``.

        ``p`` is the pole tip (``reward_form="tip"``, target upright above the start) or the state
        itself (``"state"``, target the upright state).
        """
        if self.reward_form == "state":
            return float(saturating_reward(np.asarray(state), upright_state(self.state_dim), self.reward_width))
        return float(saturating_reward(self.pole_tip(state), self.target, self.reward_width))

    def _observe(self) -> np.ndarray:
        obs = self.state.copy()
        if self.noise_std > 0:
            obs = obs + self.noise_std * self.np_random.standard_normal(self.state_dim)
        return obs

    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.size != 1:
            raise ValueError(f"action must have shape (1,), got shape {a.shape}")
        a = a.reshape(1)
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a[0]!r}")
        return np.clip(a, -self.max_action, self.max_action)

    # ----------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Draw the start state ``N(0, 0.1^2 I)`` (or take ``options["state"]``); return ``(obs [S], info)``."""
        super().reset(seed=seed)
        if options is not None and options.get("state") is not None:
            s = np.array(options["state"], dtype=np.float64).reshape(-1)
            if s.shape != (self.state_dim,) or not np.isfinite(s).all():
                raise ValueError(f"options['state'] must be a finite array of shape ({self.state_dim},)")
            self.state = s
        else:
            self.state = 0.1 * self.np_random.standard_normal(self.state_dim)
        self._last_action = 0.0
        return self._observe(), {"state": self.state.copy()}

    def step(self, action):
        """Apply ``action [1]`` for ``dt``; return ``(obs [S], reward, False, False, info)``."""
        a = self._check_action(action)
        self.state = rk4_zoh(self.dynamics, self.state, self.actuation * a, self.dt, self.substeps)
        self._last_action = float(a[0])
        reward = self.reward(self.state)
        return self._observe(), reward, False, False, {"state": self.state.copy(), "action": a}

    def render(self):
        """``[H, W, 3]`` uint8 image of the true state when ``render_mode == "rgb_array"``, else ``None``."""
        if self.render_mode != "rgb_array":
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._fig is None:
            self._fig = Figure(figsize=self.figsize, dpi=100)
            FigureCanvasAgg(self._fig)
            self._ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
            self._artists = self._init_draw(self._ax)
        self._draw(self._ax, self._artists, self.state)
        self._fig.canvas.draw()
        return np.array(self._fig.canvas.buffer_rgba())[..., :3].copy()

    def _init_draw(self, ax) -> dict:
        """Create the artists once; return them by name."""
        raise NotImplementedError

    def _draw(self, ax, artists: dict, state: np.ndarray) -> None:
        """Move the artists to ``state [S]``."""
        raise NotImplementedError

    def close(self):
        """Release the figure."""
        if self._fig is not None:
            self._fig.clear()
        self._fig = None
        self._ax = None
        self._artists = None
        super().close()
