"""Tests of the pendulum and cart-pole swing-up environments (issue 4)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.integrate import solve_ivp

import fleet_rl  # noqa: F401  (registers the environments)
from fleet_rl.envs import CARTPOLE_FLEET, CARTPOLE_ID, PENDULUM_FLEET, PENDULUM_ID, make_fleet
from fleet_rl.pilco.reward import pole_tip, saturating_reward, tip_target

IDS = [PENDULUM_ID, CARTPOLE_ID]


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    observations, states, rewards = [obs], [env.unwrapped.state.copy()], []
    for a in actions:
        obs, r, terminated, truncated, _ = env.step(np.array([a]))
        observations.append(obs)
        states.append(env.unwrapped.state.copy())
        rewards.append(r)
    return np.array(observations), np.array(states), np.array(rewards)


@pytest.mark.filterwarnings("ignore:.*Box (action|observation) space:UserWarning")
@pytest.mark.parametrize("env_id", IDS)
def test_check_env_and_spaces(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)  # may warn (recommendations), must not fail
    dim = 2 if env_id == PENDULUM_ID else 4
    assert env.observation_space.shape == (dim,) and env.observation_space.dtype == np.float64
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float64
    assert env.spec.max_episode_steps == 40
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        assert not terminated
        if truncated:
            break
    assert steps == 40


@pytest.mark.parametrize("env_id", IDS)
def test_render_rgb_array(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    env.step(env.action_space.high)
    img2 = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img2.shape == img.shape and not np.array_equal(img, img2)
    env.close()
    assert gym.make(env_id).unwrapped.render() is None  # render_mode=None draws nothing


def test_render_cart_far_from_start():
    env = gym.make(CARTPOLE_ID, render_mode="rgb_array")
    env.reset(seed=0, options={"state": [25.0, 0.0, 1.0, 0.0]})
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_seeding(env_id):
    actions = np.random.default_rng(1).uniform(-2, 2, 15)
    o1, s1, r1 = rollout(gym.make(env_id), 3, actions)
    o2, s2, r2 = rollout(gym.make(env_id), 3, actions)
    o3, s3, _ = rollout(gym.make(env_id), 4, actions)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(r1, r2)
    assert not np.allclose(s1[0], s3[0]) and not np.allclose(o1, o3)


@pytest.mark.parametrize("env_id", IDS)
def test_noise_only_on_observations(env_id):
    env = gym.make(env_id, noise_std=0.05)
    _, s, _ = rollout(env, 0, np.zeros(10))
    o, _, _ = rollout(env, 0, np.zeros(10))
    noise = o - s
    assert 0.01 < noise.std() < 0.1
    env0 = gym.make(env_id, noise_std=0.0)
    o0, s0, _ = rollout(env0, 0, np.zeros(10))
    np.testing.assert_array_equal(o0, s0)
    # the true trajectory does not depend on the measurement noise
    np.testing.assert_allclose(s, s0, rtol=0, atol=0)


def test_start_distribution():
    env = gym.make(CARTPOLE_ID, noise_std=0.0)
    starts = np.array([env.reset(seed=i)[0] for i in range(400)])
    assert np.all(np.abs(starts.mean(0)) < 0.02)
    assert np.all(np.abs(starts.std(0) - 0.1) < 0.015)


@pytest.mark.parametrize(
    ("env_id", "state"),
    [
        (PENDULUM_ID, [2.0, 1.5]),
        (PENDULUM_ID, [0.3, -4.0]),
        (CARTPOLE_ID, [0.2, 1.0, 2.5, -3.0]),
        (CARTPOLE_ID, [0, -2, 0.5, 6]),
    ],
)
def test_energy_conserved_without_friction(env_id, state):
    env = gym.make(env_id, friction=0.0, noise_std=0.0)
    env.reset(seed=0, options={"state": state})
    u = env.unwrapped
    e0 = u.energy(u.state)
    scale = max(abs(e0), abs(u.energy(np.zeros_like(u.state))))  # |E0|, at least m g l / 2
    for _ in range(40):
        env.step(np.zeros(1))
    assert abs(u.energy(u.state) - e0) / scale <= 1e-6
    assert not np.allclose(u.state, state)  # it did move


def test_energy_formulas_match_dynamics():
    """``dE/dt = (u - b v) v`` along the ODE, with ``v`` the angular (pendulum) or cart velocity."""
    rng = np.random.default_rng(0)
    for env_id, dim, vel in ((PENDULUM_ID, 2, 1), (CARTPOLE_ID, 4, 1)):
        u = gym.make(env_id).unwrapped
        for _ in range(5):
            s = rng.normal(size=dim) * 2
            a = rng.uniform(-1, 1, 1) * u.max_action
            f = u.dynamics(s, a)
            h = 1e-6
            de = (u.energy(s + h * f) - u.energy(s - h * f)) / (2 * h)
            # pendulum: power of torque and friction on θ̇ (index 1); cart-pole: of force and friction on ẋ (index 1)
            np.testing.assert_allclose(de, (a[0] - u.friction * s[vel]) * s[vel], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("env_id", IDS)
def test_step_matches_solve_ivp(env_id):
    rng = np.random.default_rng(0)
    kwargs = [{}] if env_id == PENDULUM_ID else CARTPOLE_FLEET
    scale = np.array([np.pi, 8.0]) if env_id == PENDULUM_ID else np.array([2.0, 5.0, np.pi, 15.0])
    for kw in kwargs:
        env = gym.make(env_id, noise_std=0.0, **kw)
        u = env.unwrapped
        for _ in range(4):
            s = rng.uniform(-1, 1, scale.size) * scale
            a = rng.uniform(-1, 1, 1) * u.max_action
            ref = solve_ivp(
                lambda t, y, a=a, u=u: u.dynamics(y, a), (0.0, u.dt), s, method="DOP853", rtol=1e-12, atol=1e-12
            ).y[:, -1]
            env.reset(seed=0, options={"state": s})
            obs, r, *_ = env.step(a)
            np.testing.assert_allclose(obs, ref, rtol=0, atol=1e-6)
            tip = pole_tip(ref, u.length, cart=env_id == CARTPOLE_ID)
            assert r == pytest.approx(saturating_reward(tip, tip_target(u.length), 0.5), abs=1e-9)


def test_dynamics_values():
    """The ODE right-hand sides against the equations of motion in the envs' docstrings at a hand-picked point."""
    p = gym.make(PENDULUM_ID, mass=1.5, length=0.8, friction=0.02).unwrapped
    th, dth, a = 1.1, -0.4, 0.7
    expect = (a - 0.02 * dth - 1.5 * 9.82 * 0.8 * np.sin(th) / 2) / (1.5 * 0.8**2 / 3)
    np.testing.assert_allclose(p.dynamics(np.array([th, dth]), [a]), [dth, expect])
    c = gym.make(CARTPOLE_ID, pole_length=0.7, pole_mass=0.5, cart_mass=0.3, friction=0.1).unwrapped
    x, dx, th, dth, a = 0.1, 0.5, 2.0, 1.3, -3.0
    M, m, l, b, g = 0.3, 0.5, 0.7, 0.1, 9.82
    s, co = np.sin(th), np.cos(th)
    ddx = (2 * m * l * dth**2 * s + 3 * m * g * s * co + 4 * a - 4 * b * dx) / (4 * (M + m) - 3 * m * co**2)
    ddth = (-3 * m * l * dth**2 * s * co - 6 * (M + m) * g * s - 6 * (a - b * dx) * co) / (
        4 * l * (M + m) - 3 * m * l * co**2
    )
    np.testing.assert_allclose(c.dynamics(np.array([x, dx, th, dth]), [a]), [dx, ddx, dth, ddth])


def test_heavier_pendulum_swings_slower():
    peaks = []
    for mass in (1.0, 1.5):
        env = gym.make(PENDULUM_ID, mass=mass, noise_std=0.0)
        env.reset(seed=0, options={"state": [0.0, 0.0]})
        for _ in range(5):
            env.step(np.array([2.5]))
        peaks.append(env.unwrapped.state[0])
    assert 0 < peaks[1] < peaks[0]


def test_heavier_cart_accelerates_less():
    xs = []
    for cart_mass in (0.5, 0.8):
        env = gym.make(CARTPOLE_ID, cart_mass=cart_mass, noise_std=0.0)
        env.reset(seed=0, options={"state": [0.0, 0.0, 0.0, 0.0]})
        env.step(np.array([10.0]))
        xs.append(env.unwrapped.state[:2])
    assert 0 < xs[1][0] < xs[0][0] and 0 < xs[1][1] < xs[0][1]


@pytest.mark.parametrize(
    ("env_id", "name", "value"),
    [
        (PENDULUM_ID, "mass", 0.0),
        (PENDULUM_ID, "mass", float("nan")),
        (PENDULUM_ID, "length", -1.0),
        (PENDULUM_ID, "friction", -0.1),
        (PENDULUM_ID, "friction", float("nan")),
        (PENDULUM_ID, "max_torque", 0.0),
        (PENDULUM_ID, "dt", 0.0),
        (PENDULUM_ID, "gravity", float("nan")),
        (PENDULUM_ID, "noise_std", -0.01),
        (CARTPOLE_ID, "pole_length", 0.0),
        (CARTPOLE_ID, "pole_mass", -0.5),
        (CARTPOLE_ID, "cart_mass", float("nan")),
        (CARTPOLE_ID, "friction", -1.0),
        (CARTPOLE_ID, "max_force", -10.0),
        (CARTPOLE_ID, "dt", -0.1),
        (CARTPOLE_ID, "gravity", 0.0),
        (CARTPOLE_ID, "noise_std", float("nan")),
    ],
)
def test_bad_parameters(env_id, name, value):
    with pytest.raises(ValueError, match=name) as info:
        gym.make(env_id, **{name: value})
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises(env_id, bad):
    env = gym.make(env_id)
    env.reset(seed=0)
    before = env.unwrapped.state.copy()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([bad]))
    np.testing.assert_array_equal(env.unwrapped.state, before)


@pytest.mark.parametrize("env_id", IDS)
def test_actions_clipped(env_id):
    env = gym.make(env_id)
    high = env.action_space.high[0]
    for sign in (1.0, -1.0):
        _, s_bound, r_bound = rollout(env, 5, sign * np.full(5, high))
        _, s_big, r_big = rollout(env, 5, sign * np.full(5, 100.0 * high))
        np.testing.assert_array_equal(s_bound, s_big)
        np.testing.assert_array_equal(r_bound, r_big)


def test_angles_not_wrapped():
    env = gym.make(PENDULUM_ID, friction=0.0, noise_std=0.0)
    env.reset(seed=0, options={"state": [np.pi, 12.0]})
    for _ in range(10):
        env.step(np.zeros(1))
    assert env.unwrapped.state[0] > 2 * np.pi


def test_make_fleet():
    envs = make_fleet("cartpole", CARTPOLE_FLEET, noise_std=0.0)
    assert len(envs) == 5
    table = [(0.50, 0.50, 0.50), (0.55, 0.50, 0.50), (0.70, 0.50, 0.30), (0.30, 0.30, 0.30), (0.50, 0.50, 0.80)]
    for env, (l, m, M) in zip(envs, table, strict=True):
        u = env.unwrapped
        assert (u.pole_length, u.pole_mass, u.cart_mass) == (l, m, M)
        assert u.noise_std == 0.0 and u.friction == 0.1 and u.max_force == 10.0
        assert env.spec.id == CARTPOLE_ID
    pend = make_fleet(PENDULUM_ID, PENDULUM_FLEET, friction=0.05)
    assert [e.unwrapped.mass for e in pend] == [1.0, 1.5]
    assert all(e.unwrapped.friction == 0.05 for e in pend)
    # an agent's own entry overrides the common one
    assert make_fleet("pendulum", [{"mass": 2.0}], mass=1.0)[0].unwrapped.mass == 2.0


def test_defaults():
    p = gym.make(PENDULUM_ID).unwrapped
    got = (p.mass, p.length, p.friction, p.max_torque, p.dt, p.gravity, p.noise_std, p.reward_width)
    assert got == (1.0, 1.0, 0.01, 2.5, 0.1, 9.82, 0.01, 0.5)
    c = gym.make(CARTPOLE_ID).unwrapped
    assert (c.pole_length, c.pole_mass, c.cart_mass, c.friction, c.max_force) == (0.5, 0.5, 0.5, 0.1, 10.0)
