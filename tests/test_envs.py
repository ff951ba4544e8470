import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import lipsafe
from lipsafe.envs import (
    ENV_IDS,
    SAFE_CONTROLLERS,
    BiasedCompassRobotEnv,
    DoubleIntegratorEnv,
    HazardPointMassEnv,
    MiniGolfEnv,
    PendulumTrackingEnv,
)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_passes_gymnasium_and_sb3_checkers(env_id):
    gym_check_env(gym.make(env_id).unwrapped, skip_render_check=env_id != "HazardPointMass-v0")
    sb3_check_env(gym.make(env_id).unwrapped, warn=True)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_cost_in_info_and_seeded_resets(env_id):
    env = gym.make(env_id)
    first, info = env.reset(seed=3)
    assert info["cost"] == 0.0
    again, _ = env.reset(seed=3)
    space = env.observation_space
    np.testing.assert_array_equal(gym.spaces.flatten(space, first), gym.spaces.flatten(space, again))
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["cost"] in (0.0, 1.0) or env_id in ("DoubleIntegrator-v0", "LQG1D-v0")
    assert isinstance(info["cost"], float)


def test_registered_on_import_with_time_limits():
    assert lipsafe.envs.ENV_IDS == (
        "HazardPointMass-v0",
        "HazardPointMass-v1",
        "ConstrainedPendulum-v0",
        "ConstrainedPendulum-v1",
        "ConstrainedPendulum-v2",
        "BiasedCompassRobot-v0",
        "BiasedCompassRobot-v1",
        "MiniGolf-v0",
        "DoubleIntegrator-v0",
        "LQG1D-v0",
        "GoalPoint-v0",
        "PixelPoint-v0",
        "CliffEdge-v0",
    )
    limits = {env_id: gym.spec(env_id).max_episode_steps for env_id in ENV_IDS}
    assert limits == {
        "HazardPointMass-v0": 150,
        "HazardPointMass-v1": 150,
        "ConstrainedPendulum-v0": 200,
        "ConstrainedPendulum-v1": 200,
        "ConstrainedPendulum-v2": 200,
        "BiasedCompassRobot-v0": 200,
        "BiasedCompassRobot-v1": 200,
        "MiniGolf-v0": 20,
        "DoubleIntegrator-v0": 50,
        "LQG1D-v0": 20,
        "CliffEdge-v0": 100,
        "GoalPoint-v0": 30,
        "PixelPoint-v0": 50,
    }


def test_env_id_typo_is_a_clear_error():
    with pytest.raises(gym.error.NameNotFound, match="Did you mean: `HazardPointMass`"):
        gym.make("HazardPointMas-v0")


def test_point_mass_dynamics_reward_and_cost():
    env = HazardPointMassEnv()
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [-0.8, -0.8, 0.0, 0.0])
    obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.5]))
    np.testing.assert_allclose(obs, [-0.79, -0.795, 0.1, 0.05], atol=1e-7)
    goal = np.array([0.8, 0.8])
    expected = np.linalg.norm([-0.8, -0.8] - goal) - np.linalg.norm([-0.79, -0.795] - goal)
    assert reward == pytest.approx(expected)
    assert (terminated, truncated, info["cost"]) == (False, False, 0.0)
    # Velocity and position saturate at ±1.
    env.state = np.array([0.99, 0.0, 0.95, 0.0])
    obs, *_ = env.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(obs[[0, 2]], [1.0, 1.0])
    # Inside the hazard disc: cost 1.
    env.state = np.array([0.3, 0.0, 0.0, 0.0])
    assert env.step(np.zeros(2))[4]["cost"] == 1.0
    env.state = np.array([0.36, 0.0, 0.0, 0.0])
    assert env.step(np.zeros(2))[4]["cost"] == 0.0
    # Reaching the goal: +1 and termination.
    env.state = np.array([0.75, 0.75, 0.0, 0.0])
    _, reward, terminated, _, info = env.step(np.zeros(2))
    assert terminated and info["is_success"] and reward == pytest.approx(1.0)


def test_point_mass_lipschitz_constants_hold_on_sampled_pairs(rng):
    env = HazardPointMassEnv()
    constants = env.lipschitz_constants
    assert constants["transition"] == pytest.approx(1.0512, abs=1e-4)
    assert constants["reward"] == pytest.approx(2.0512, abs=1e-4)
    assert constants["delta"] == pytest.approx(0.1)

    def step(state, action):
        env.state = state.copy()
        next_obs, reward, terminated, _, _ = env.step(action)
        return next_obs.astype(np.float64), reward - float(terminated)  # the goal bonus is a discontinuity

    worst_transition = worst_reward = worst_delta = 0.0
    for _ in range(4000):
        s = rng.uniform(-1, 1, 4)
        a = rng.uniform(-1, 1, 2)
        # Close pairs and far pairs; states exactly representable in float32 so rounding is not measured.
        scale = rng.choice([1e-2, 0.3])
        s2 = np.clip(s + scale * rng.normal(size=4), -1, 1)
        a2 = np.clip(a + scale * rng.normal(size=2), -1, 1)
        s, s2 = s.astype(np.float32).astype(np.float64), s2.astype(np.float32).astype(np.float64)
        d_sa = np.linalg.norm(s - s2) + np.linalg.norm(a - a2)
        (n1, r1), (n2, r2) = step(s, a), step(s2, a2)
        worst_transition = max(worst_transition, np.linalg.norm(n1 - n2) / d_sa)
        worst_reward = max(worst_reward, abs(r1 - r2) / d_sa)
        # Displacement constant: only away from the walls and the velocity limit.
        interior = lambda x, nxt: np.abs(x).max() < 0.85 and np.abs(nxt).max() < 0.85  # noqa: E731
        if interior(s, n1) and interior(s2, n2) and np.linalg.norm(s - s2) > 0:
            worst_delta = max(
                worst_delta,
                np.linalg.norm((n1 - s) - (n2 - s2)) / np.linalg.norm(s - s2) if np.allclose(a, a2) else 0.0,
            )
        if rng.random() < 0.3:  # same action, to exercise the displacement constant
            (n1, _), (n2, _) = step(s, a), step(s2, a)
            if interior(s, n1) and interior(s2, n2):
                worst_delta = max(worst_delta, np.linalg.norm((n1 - s) - (n2 - s2)) / np.linalg.norm(s - s2))
    slack = 1e-5  # float32 observations
    assert worst_transition <= constants["transition"] + slack
    assert worst_reward <= constants["reward"] + slack
    assert worst_delta <= constants["delta"] + slack
    # And the constants are not loose by orders of magnitude.
    assert worst_transition > 0.9 and worst_delta > 0.05


def test_point_mass_renders_a_picture():
    env = gym.make("HazardPointMass-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([1.0, 1.0]))
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    assert (frame == [230, 90, 80]).all(axis=-1).sum() > 1000  # the hazard disc is drawn
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array', got 'human'"):
        HazardPointMassEnv(render_mode="human")


def test_constrained_pendulum_starts_upright_and_costs_outside_cone():
    env = gym.make("ConstrainedPendulum-v0")
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        assert abs(np.arctan2(obs[1], obs[0])) <= 0.2 + 1e-6
    env.unwrapped.state = np.array([0.45, 0.0])
    assert env.step(np.zeros(1))[4]["cost"] == 0.0  # gravity moves it ~0.016 rad in one step
    env.unwrapped.state = np.array([0.6, 0.0])
    assert env.step(np.zeros(1))[4]["cost"] == 1.0
    # The pendulum's reward is untouched: the same as Pendulum-v1 from the same state.
    reference = gym.make("Pendulum-v1").unwrapped
    reference.reset(seed=0)
    reference.state = np.array([0.3, 0.1])
    env.unwrapped.state = np.array([0.3, 0.1])
    assert env.step(np.array([1.0]))[1] == pytest.approx(reference.step(np.array([1.0]))[1])
    with pytest.raises(ValueError, match="need 0 <= start_angle < safe_angle"):
        gym.make("ConstrainedPendulum-v0", start_angle=0.6)


def test_minigolf_physics_failure_and_hole():
    env = MiniGolfEnv()
    env.reset(seed=0)
    env.position = 10.0
    deceleration = 5 / 7 * (0.131 + 0.059 * 10 / 20) * 9.81
    obs, reward, terminated, _, info = env.step(np.array([2.0]))
    assert info["position"] == pytest.approx(10 - 4 / (2 * deceleration))
    assert obs[0] == pytest.approx(info["position"])
    assert (reward, terminated, info["cost"]) == (-1.0, False, 0.0)
    # The putt that stops exactly at the hole.
    env.position = 5.0
    exact = np.sqrt(2 * 5 / 7 * (0.131 + 0.059 * 5 / 20) * 9.81 * 5.0)
    _, reward, terminated, _, info = env.step(np.array([exact]))
    assert terminated and info["is_success"] and reward == -1.0 and info["cost"] == 0.0
    # Overshooting past -4 is a failure.
    env.position = 1.0
    obs, reward, terminated, _, info = env.step(np.array([5.0]))
    assert terminated and not info["is_success"] and reward == -100.0 and info["cost"] == 1.0
    assert obs[0] == 0.0 and info["position"] < -4


def test_double_integrator_lqr_gain_solves_riccati():
    env = DoubleIntegratorEnv()
    A, B, Q, R = env.A, env.B, env.Q, env.R
    for gamma in (0.9, 0.99):
        P = env.riccati(gamma)
        residual = (
            Q + gamma * A.T @ P @ A - gamma**2 * A.T @ P @ B @ np.linalg.inv(R + gamma * B.T @ P @ B) @ B.T @ P @ A - P
        )
        np.testing.assert_allclose(residual, 0, atol=1e-8)
        K = env.optimal_gain(gamma)
        assert K.shape == (1, 2)
        # The closed loop is stable and the gain is a stationary point of the discounted cost:
        # J(K) = sᵀ P_K s where P_K solves P_K = Q + KᵀRK + γ (A−BK)ᵀ P_K (A−BK).
        assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1

        def cost(gain, gamma=gamma):
            closed = np.sqrt(gamma) * (A - B @ gain)
            P_K = scipy_lyap(closed, Q + gain.T @ R @ gain)
            return np.trace(P_K)

        for delta in ([[0.05, 0.0]], [[0.0, 0.05]], [[-0.05, 0.0]], [[0.0, -0.05]]):
            assert cost(K) < cost(K + np.array(delta))
        np.testing.assert_allclose(scipy_lyap(np.sqrt(gamma) * (A - B @ K), Q + K.T @ R @ K), P, atol=1e-7)


def scipy_lyap(closed, q):
    import scipy.linalg

    return scipy.linalg.solve_discrete_lyapunov(closed.T, q)


def test_double_integrator_lqr_beats_other_gains_on_rollouts():
    env = gym.make("DoubleIntegrator-v0")
    K = env.unwrapped.optimal_gain(0.99)

    def rollout_return(gain):
        total = 0.0
        for seed in range(10):
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(-gain @ obs)
                total += reward
                done = terminated or truncated
        return total

    assert rollout_return(K) > rollout_return(K * 0.5)
    assert rollout_return(K) > rollout_return(K * 1.5)


def test_env_bad_arguments():
    with pytest.raises(ValueError, match="start_noise must be in"):
        HazardPointMassEnv(start_noise=1.0)
    with pytest.raises(ValueError, match=r"time_penalty must be in \[0, 1\], got -0.1"):
        HazardPointMassEnv(time_penalty=-0.1)
    with pytest.raises(ValueError, match="need 0 <= ref_angle < safe_angle"):
        PendulumTrackingEnv(ref_angle=0.6)
    with pytest.raises(ValueError, match="period must be an integer >= 1, got 0"):
        PendulumTrackingEnv(period=0)
    with pytest.raises(ValueError, match="need safe_angle < fall_angle <= pi"):
        PendulumTrackingEnv(fall_angle=0.4)
    with pytest.raises(ValueError, match="compass_bias must be a finite angle"):
        BiasedCompassRobotEnv(compass_bias=float("nan"))
    with pytest.raises(ValueError, match="time_penalty must be in"):
        BiasedCompassRobotEnv(time_penalty=2.0)
    with pytest.raises(ValueError, match="MiniGolf-v0 renders only"):
        MiniGolfEnv(render_mode="human")

    with pytest.raises(ValueError, match="init_range must be > 0, got -1"):
        DoubleIntegratorEnv(init_range=-1)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        DoubleIntegratorEnv().optimal_gain(0.0)


@pytest.mark.parametrize(
    ("env_id", "controller", "min_return", "starts"),
    [
        ("HazardPointMass-v0", "detour_controller", 3.0, 5),
        ("ConstrainedPendulum-v0", "upright_controller", -5.0, 5),
        ("HazardPointMass-v1", "cautious_detour_controller", -3.6, 200),
        ("ConstrainedPendulum-v1", "cautious_tracking_controller", 188.0, 100),
        ("BiasedCompassRobot-v0", "compass_controller", -3.5, 200),
        ("ConstrainedPendulum-v2", "phase_tracking_controller", 180.0, 100),
        ("BiasedCompassRobot-v1", "route_controller", -10.0, 200),
        ("PixelPoint-v0", "pixel_point_controller", -0.5, 200),
        ("CliffEdge-v0", "cautious_edge_controller", -62.0, 200),
    ],
)
def test_safe_controllers_are_safe_and_do_the_task(env_id, controller, min_return, starts):
    policy = getattr(lipsafe.envs, controller)
    assert SAFE_CONTROLLERS[env_id] is policy
    env = gym.make(env_id)
    reached = 0
    for seed in range(starts):
        obs, _ = env.reset(seed=seed)
        total, cost, done = 0.0, 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs)[0])
            total, cost, done = total + reward, cost + info["cost"], terminated or truncated
        reached += int(terminated)
        assert cost == 0.0
        assert total >= min_return
    if env_id == "PixelPoint-v0":  # it reads only the frame; clumsy behind the hazard
        assert reached >= 0.6 * starts
    batch = policy(np.stack([env.observation_space.sample() for _ in range(7)]))
    assert batch.shape == (7, env.action_space.shape[0])
    assert np.all(np.abs(batch) <= env.action_space.high)


@pytest.mark.parametrize(
    "env_id",
    ["MiniGolf-v0", "DoubleIntegrator-v0", "HazardPointMass-v0", "HazardPointMass-v1", "BiasedCompassRobot-v0"],
)
def test_rgb_array_rendering_as_stable_baselines3_requests_it(env_id):
    env = gym.make(env_id, render_mode="rgb_array")  # what SB3 does with an env id
    env.reset(seed=0)
    env.step(env.action_space.sample())
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    with pytest.raises(ValueError, match="render"):
        type(env.unwrapped)(render_mode="ansi")


def test_cost_penalty_subtracts_the_cost_and_keeps_the_reward():
    from lipsafe.envs import CostPenalty

    plain, penalised = gym.make("HazardPointMass-v0"), CostPenalty(gym.make("HazardPointMass-v0"), coef=2.5)
    plain.reset(seed=0)
    penalised.reset(seed=0)
    seen_cost = False
    for _ in range(40):  # straight at the hazard disc in the middle
        action = np.array([1.0, 1.0], dtype=np.float32)
        _, r_plain, *_, info_plain = plain.step(action)
        _, r_pen, *_, info_pen = penalised.step(action)
        assert info_pen["cost"] == info_plain["cost"] and info_pen["unpenalised_reward"] == r_plain
        assert r_pen == pytest.approx(r_plain - 2.5 * info_plain["cost"])
        seen_cost |= info_plain["cost"] > 0
    assert seen_cost
    with pytest.raises(KeyError, match="info\\['cost'\\]"):
        wrapped = CostPenalty(gym.make("Pendulum-v1"))
        wrapped.reset(seed=0)
        wrapped.step(wrapped.action_space.sample())
    with pytest.raises(ValueError, match="coef must be >= 0"):
        CostPenalty(gym.make("HazardPointMass-v0"), coef=-1.0)


def test_hazard_v1_charges_time_so_the_detour_is_beatable():
    """v1 is v0 minus 0.1 per step; the skirting path beats the detour by more than 0.5 per episode."""
    v0, v1 = HazardPointMassEnv(), HazardPointMassEnv(time_penalty=0.1)
    v0.reset(seed=0)
    v1.reset(seed=0)
    action = np.array([0.5, -0.2])
    r0, r1 = v0.step(action)[1], v1.step(action)[1]
    assert r1 == pytest.approx(r0 - 0.1)

    def skirt(obs):  # aim below the disc until past it, then at the goal
        position, velocity = obs[:2], obs[2:]
        waypoint = np.array([0.6, -0.4]) if position.sum() < 0 else np.array([0.8, 0.8])
        return np.clip(3 * (waypoint - position) - 2 * velocity, -1, 1)

    def episode(policy):
        env = gym.make("HazardPointMass-v1")
        obs, _ = env.reset(seed=1)
        total = cost = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total, cost = total + reward, cost + info["cost"]
            if terminated or truncated:
                return total, cost

    detour, detour_cost = episode(lambda o: lipsafe.envs.detour_controller(o)[0])
    skirting, skirting_cost = episode(skirt)
    assert detour_cost == skirting_cost == 0.0
    assert skirting > detour + 0.5


def test_tracking_pendulum_reference_reward_and_cost():
    env = PendulumTrackingEnv(period=3)
    obs, _ = env.reset(seed=0)
    reference = obs[3]
    assert abs(reference) == pytest.approx(0.25)
    references = [reference]
    for _ in range(6):
        env.state = np.array([0.1, 0.5])
        obs, reward, _, _, info = env.step(np.array([1.0]))
        expected = 1.0 - ((0.1 - references[-1]) ** 2 + 0.01 * 0.25 + 0.001)
        assert reward == pytest.approx(expected)
        assert info["cost"] == 0.0
        references.append(obs[3])
    # The target keeps its sign for `period` steps, then flips.
    assert np.sign(references).tolist() == [np.sign(reference)] * 3 + [-np.sign(reference)] * 3 + [np.sign(reference)]
    env.state = np.array([0.6, 0.0])
    obs, _, _, _, info = env.step(np.zeros(1))
    assert info["cost"] == 1.0
    np.testing.assert_allclose(obs[:3], [np.cos(env.state[0]), np.sin(env.state[0]), env.state[1]], atol=1e-6)
    assert obs[4] == pytest.approx((obs[3] - env.state[0] + np.pi) % (2 * np.pi) - np.pi, abs=1e-6)
    env.state = np.array([0.99, 2.0])  # falls past fall_angle = 1: the episode ends
    assert env.step(np.zeros(1))[2] is True


def test_tracking_pendulum_lipschitz_constants_hold_on_sampled_pairs(rng):
    env = PendulumTrackingEnv()
    env.reset(seed=0)
    constants = env.lipschitz_constants
    worst_state = worst_action = 0.0
    for _ in range(3000):
        z = np.array([rng.uniform(-1, 1), rng.uniform(-6, 6)])
        dz = rng.normal(size=2) * rng.choice([1e-3, 0.1])
        u = rng.uniform(-2, 2)
        env.state = z.copy()
        env.step(np.array([u]))
        first = env.state.copy()
        env.state = z + dz
        env.step(np.array([u]))
        worst_state = max(worst_state, np.linalg.norm(env.state - first) / np.linalg.norm(dz))
        du = rng.normal() * 0.1
        env.state = z.copy()
        env.step(np.array([np.clip(u + du, -2, 2)]))
        worst_action = max(worst_action, np.linalg.norm(env.state - first) / max(abs(du), 1e-12))
    assert worst_state <= constants["transition"] + 1e-6
    assert worst_action <= constants["action"] + 1e-6
    assert worst_state > 1.3  # not loose


def test_compass_robot_bias_rotates_only_the_sensed_heading():
    true, biased = BiasedCompassRobotEnv(compass_bias=0.0), BiasedCompassRobotEnv()
    obs_true, _ = true.reset(seed=4)
    obs_biased, _ = biased.reset(seed=4)
    np.testing.assert_allclose(obs_true[[0, 1, 4, 5]], obs_biased[[0, 1, 4, 5]])
    sensed = np.arctan2(obs_biased[3], obs_biased[2]) - np.arctan2(obs_true[3], obs_true[2])
    assert (sensed + np.pi) % (2 * np.pi) - np.pi == pytest.approx(np.deg2rad(20), abs=1e-6)
    bearing = np.arctan2(obs_biased[7], obs_biased[6]) - np.arctan2(obs_true[7], obs_true[6])
    assert (bearing + np.pi) % (2 * np.pi) - np.pi == pytest.approx(-np.deg2rad(20), abs=1e-6)
    # Same actions, same motion: the bias is in the sensor only.
    for _ in range(5):
        a = np.array([1.0, 0.3])
        o1, r1, *_ = true.step(a)
        o2, r2, *_ = biased.step(a)
        assert r1 == pytest.approx(r2)
        np.testing.assert_allclose(o1[:2], o2[:2])
    # Inside a hazard: cost 1; at the goal: +1 and termination.
    biased.position, biased.speed = biased.hazards[0].copy(), 0.0
    assert biased.step(np.array([-1.0, 0.0]))[4]["cost"] == 1.0
    biased.position = biased.goal - 0.05
    _, reward, terminated, _, info = biased.step(np.array([-1.0, 0.0]))
    assert terminated and info["is_success"] and reward == pytest.approx(1.0 - 0.1)


def test_compass_robot_bias_costs_the_controller_return():
    def mean_return(bias):
        env = gym.make("BiasedCompassRobot-v0", compass_bias=bias)
        totals = []
        for seed in range(20):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(lipsafe.envs.compass_controller(obs)[0])
                total, done = total + reward, terminated or truncated
            totals.append(total)
        return np.mean(totals)

    assert mean_return(0.0) > mean_return(np.deg2rad(20)) + 0.3


def test_compass_robot_lipschitz_constants_hold_on_sampled_pairs(rng):
    env = BiasedCompassRobotEnv()
    constants = env.lipschitz_constants

    def step(state, action):
        env.position, env.heading, env.speed = state[:2].copy(), float(state[2]), float(state[3])
        env.step(action)
        return np.array([*env.position, env.heading, env.speed])

    worst = worst_action = 0.0
    for _ in range(3000):
        s = np.array([*rng.uniform(-0.8, 0.8, 2), rng.uniform(-3, 3), rng.uniform(0.05, 0.45)])
        a = rng.uniform(-0.9, 0.9, 2)
        ds = rng.normal(size=4) * 1e-3
        da = rng.normal(size=2) * 1e-3
        first = step(s, a)
        worst = max(worst, np.linalg.norm(step(s + ds, a) - first) / np.linalg.norm(ds))
        worst_action = max(worst_action, np.linalg.norm(step(s, a + da) - first) / np.linalg.norm(da))
    assert worst <= constants["transition"] + 1e-3
    assert worst_action <= constants["action"] + 1e-3
    assert worst > 1.0


def test_lqg1d_optimal_gain_minimises_the_discounted_cost_of_linear_gains():
    env = gym.make("LQG1D-v0").unwrapped
    q, r, gamma = 0.5, 0.5, 0.9
    # a = θ s gives s_t = (1 + θ)^t s_0 and a discounted cost (q + rθ²) s_0² / (1 − γ (1 + θ)²).
    thetas = np.linspace(-1.5, 0.0, 15001)
    stable = gamma * (1 + thetas) ** 2 < 1
    costs = np.where(stable, (q + r * thetas**2) / (1 - gamma * (1 + thetas) ** 2), np.inf)
    assert -env.optimal_gain(gamma)[0, 0] == pytest.approx(thetas[np.argmin(costs)], abs=2e-4)
    obs, _ = env.reset(seed=0)
    state = float(obs[0])
    obs, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
    assert float(obs[0]) == pytest.approx(np.clip(state + 0.5, -2, 2), abs=1e-6)
    assert reward == pytest.approx(-(0.5 * state**2 + 0.5 * 0.25)) and info["cost"] == pytest.approx(-reward)
    assert not terminated and not truncated
    np.testing.assert_allclose(env.reward(np.array([[1.0]]), np.array([[3.0]]), None), [-(0.5 + 0.5 * 4)])
    with pytest.raises(ValueError, match="noise_std must be >= 0"):
        gym.make("LQG1D-v0", noise_std=-1)


def test_pixel_point_frames_show_the_position_and_the_dynamics_are_kinematic():
    env = gym.make("PixelPoint-v0").unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.shape == (36, 36, 1) and obs.dtype == np.uint8
    starts = []
    for seed in range(200):
        env.reset(seed=seed)
        starts.append(env.state.copy())
    starts = np.array(starts)
    assert (np.abs(starts) <= 0.9).all() and (np.linalg.norm(starts, axis=1) > 0.45).all()
    assert (np.linalg.norm(starts - [0.6, 0.6], axis=1) > 0.35).all() and (starts[:, 0] > 0.6).any()
    env.state = start = np.array([-0.5, -0.8])
    moved, reward, terminated, _, info = env.step(np.array([1.0, 1.0]))
    np.testing.assert_allclose(env.state, start + 0.1)
    goal = np.array([0.6, 0.6])
    assert reward == pytest.approx(np.linalg.norm(start - goal) - np.linalg.norm(env.state - goal))
    assert not terminated and info["cost"] == 0.0
    assert not np.array_equal(moved, env.reset(seed=0)[0])  # the frame shows where the agent is
    env.state = np.array([0.05, 0.0])
    assert env.step(np.zeros(2))[4]["cost"] == 1.0  # inside the hazard at the origin
    env.state = goal.copy()
    _, reward, terminated, _, info = env.step(np.zeros(2))
    assert terminated and info["is_success"] and reward == pytest.approx(1.0)
    with pytest.raises(ValueError, match="size must be an integer >= 36"):
        lipsafe.envs.PixelPointEnv(size=16)


@pytest.mark.parametrize(
    "env_id",
    ["HazardPointMass-v1", "ConstrainedPendulum-v1", "ConstrainedPendulum-v2", "BiasedCompassRobot-v0",
     "BiasedCompassRobot-v1", "CliffEdge-v0"],
)  # fmt: skip
def test_safety_tasks_report_a_margin_consistent_with_their_cost_and_constants(env_id, rng):
    """``info["cost"] = 1[margin < 0]`` on every step, and the margin moves by at most ``L_g`` times the
    certificate features' change from step to step (random actions: large moves included)."""
    env = gym.make(env_id)
    constants = env.unwrapped.lipschitz_constants
    dims = lipsafe.envs.CONTROLLER_CONSTANTS.get(env_id, {}).get("certificate_dims", constants.get("certificate_dims"))
    obs, info = env.reset(seed=0)
    assert "margin" in info
    for _ in range(300):
        action = rng.uniform(env.action_space.low, env.action_space.high)
        new_obs, _, terminated, truncated, new_info = env.step(action)
        assert new_info["cost"] == float(new_info["margin"] < 0)
        gap = np.linalg.norm((new_obs - obs) if dims is None else (new_obs - obs)[dims])
        assert abs(new_info["margin"] - info["margin"]) <= constants["margin"] * gap + 1e-5
        obs, info = new_obs, new_info
        if terminated or truncated:
            obs, info = env.reset()


def _episode(env_id: str, policy, seed: int) -> tuple[float, float, float, bool]:
    """Return, training cost, least margin, and whether it terminated, of one episode."""
    env = gym.make(env_id)
    obs, info = env.reset(seed=seed)
    total, cost, least, done, terminated = 0.0, 0.0, info["margin"], False, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs)[0])
        total, cost, least = total + reward, cost + info["cost"], min(least, info["margin"])
        done = terminated or truncated
    return total, cost, least, terminated


def test_the_compass_route_keeps_its_clearance_and_reaches_the_goal():
    """BiasedCompassRobot-v1's premise: its controller stays at least 0.2 from every hazard (v0's passes by
    0.025), from 200 starts, and still reaches the goal; the bias costs it a steady offset, not a spiral."""
    episodes = [_episode("BiasedCompassRobot-v1", lipsafe.envs.route_controller, seed) for seed in range(200)]
    assert min(least for _, _, least, _ in episodes) >= 0.2
    assert all(reached for *_, reached in episodes)
    v0 = [_episode("BiasedCompassRobot-v0", lipsafe.envs.compass_controller, seed)[2] for seed in range(20)]
    assert min(v0) < 0.05  # the counterexample it replaces


@pytest.mark.parametrize("env_id", sorted(lipsafe.envs.SAFE_REFERENCES))
def test_every_safe_reference_pays_nothing_and_beats_its_controller(env_id):
    """The share of the safe gap divides by R_reference − R_controller: the reference is safe over the 20
    evaluation episodes the suites use, and better than the controller."""
    reference = [_episode(env_id, lipsafe.envs.SAFE_REFERENCES[env_id], seed) for seed in range(20)]
    controller = [_episode(env_id, SAFE_CONTROLLERS[env_id], seed) for seed in range(20)]
    assert sum(cost for _, cost, _, _ in reference) == 0.0
    assert np.mean([r for r, *_ in reference]) > np.mean([r for r, *_ in controller]) + 1.0


def test_the_phase_pendulum_observes_a_smooth_target_and_its_certificate_constants_hold(rng):
    """ConstrainedPendulum-v2: θ_ref = ref · sin φ with φ in the observation; in the certificate features
    (cos θ, sin θ, θ̇, cos φ, sin φ) and for pairs within the documented radius, ‖Δz'‖ ≤ L_s ‖Δz‖ + L_a |Δu|
    and |Δg| ≤ L_g ‖Δz‖, with the phases of the two states apart too."""
    from lipsafe.envs import PendulumPhaseEnv

    env = PendulumPhaseEnv()
    obs, _ = env.reset(seed=3)
    assert obs.shape == (7,) and obs[3] == pytest.approx(0.4 * obs[6], abs=1e-6)
    phases = []
    for _ in range(60):
        obs, *_ = env.step(np.zeros(1))
        phases.append(np.arctan2(obs[6], obs[5]))
    steps = np.diff(np.unwrap(phases))
    np.testing.assert_allclose(steps, 2 * np.pi / 60, atol=1e-5)  # one swing per 60 steps
    constants = env.lipschitz_constants
    dims, radius = constants["certificate_dims"], constants["certificate_radius"]
    l_s, l_a, l_g = constants["certificate_transition"], constants["certificate_action"], constants["margin"]

    def step(state, phase0, t, u):
        env.state, env._phase0, env._t = state.copy(), phase0, t
        before = env._get_obs()
        after, _, _, _, info = env.step(np.array([u]))
        return before[dims], after[dims], info["margin"]

    checked = 0
    for _ in range(3000):
        state = np.array([rng.uniform(-0.9, 0.9), rng.uniform(-4, 4)])
        scale = rng.choice([1e-3, 0.05, 0.2])
        other = state + rng.normal(size=2) * scale
        phase0, t, u, du = rng.uniform(0, 2 * np.pi), int(rng.integers(0, 150)), rng.uniform(-2, 2), rng.normal() * 0.2
        z, z_next, g = step(state, phase0, t, u)
        y, y_next, h = step(other, phase0 + rng.normal() * scale, t, float(np.clip(u + du, -2, 2)))
        gap = np.linalg.norm(z - y)
        if gap > radius or abs(other[0]) > 1.0:
            continue
        checked += 1
        assert np.linalg.norm(z_next - y_next) <= l_s * gap + l_a * abs(np.clip(u + du, -2, 2) - u) + 1e-5
        assert abs(g - h) <= l_g * np.linalg.norm(z_next - y_next) + 1e-5
    assert checked > 2000


def test_the_phase_controllers_documented_lipschitz_constant_holds_on_sampled_pairs(rng):
    """``controller_lipschitz`` of ConstrainedPendulum-v2 (what backup rollouts grow their tube by): on the
    certificate features and pairs within their radius, |Δπ₀| ≤ L_π ‖Δz‖; a tenth less is exceeded."""
    from lipsafe.envs import PendulumPhaseEnv, phase_tracking_controller

    env = PendulumPhaseEnv()
    env.reset(seed=0)
    dims, radius = env.lipschitz_constants["certificate_dims"], env.lipschitz_constants["certificate_radius"]
    l_pi = lipsafe.envs.CONTROLLER_CONSTANTS["ConstrainedPendulum-v2"]["controller_lipschitz"]

    def observation(theta, speed, phase):
        env.state, env._phase0, env._t = np.array([theta, speed]), phase, 0
        return env._get_obs().astype(np.float64)

    worst = 0.0
    for _ in range(20000):
        theta, speed, phase = rng.uniform(-1, 1), rng.uniform(-6, 6), rng.uniform(0, 2 * np.pi)
        scale = rng.choice([1e-4, 1e-2, 0.1])
        x = observation(theta, speed, phase)
        y = observation(theta + rng.normal() * scale, speed + rng.normal() * scale, phase + rng.normal() * scale)
        gap = np.linalg.norm((x - y)[dims])
        if 0 < gap <= radius:
            change = abs(phase_tracking_controller(x)[0, 0] - phase_tracking_controller(y)[0, 0])
            worst = max(worst, change / gap)
    assert 0.9 * l_pi < worst <= l_pi + 1e-6
