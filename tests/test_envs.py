import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import lipsafe
from lipsafe.envs import ENV_IDS, DoubleIntegratorEnv, HazardPointMassEnv, MiniGolfEnv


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
    np.testing.assert_array_equal(first, again)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["cost"] in (0.0, 1.0) or env_id == "DoubleIntegrator-v0"
    assert isinstance(info["cost"], float)


def test_registered_on_import_with_time_limits():
    assert lipsafe.envs.ENV_IDS == (
        "HazardPointMass-v0",
        "ConstrainedPendulum-v0",
        "MiniGolf-v0",
        "DoubleIntegrator-v0",
    )
    limits = {env_id: gym.spec(env_id).max_episode_steps for env_id in ENV_IDS}
    assert limits == {
        "HazardPointMass-v0": 150,
        "ConstrainedPendulum-v0": 200,
        "MiniGolf-v0": 20,
        "DoubleIntegrator-v0": 50,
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
    with pytest.raises(ValueError, match="MiniGolf-v0 renders only"):
        MiniGolfEnv(render_mode="human")

    with pytest.raises(ValueError, match="init_range must be > 0, got -1"):
        DoubleIntegratorEnv(init_range=-1)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        DoubleIntegratorEnv().optimal_gain(0.0)


@pytest.mark.parametrize(
    ("env_id", "controller", "min_return"),
    [("HazardPointMass-v0", "detour_controller", 3.0), ("ConstrainedPendulum-v0", "upright_controller", -5.0)],
)
def test_safe_controllers_are_safe_and_do_the_task(env_id, controller, min_return):
    policy = getattr(lipsafe.envs, controller)
    env = gym.make(env_id)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        total, cost, done = 0.0, 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs)[0])
            total, cost, done = total + reward, cost + info["cost"], terminated or truncated
        assert cost == 0.0
        assert total >= min_return
    batch = policy(np.stack([env.observation_space.sample() for _ in range(7)]))
    assert batch.shape == (7, env.action_space.shape[0])
    assert np.all(np.abs(batch) <= env.action_space.high)


@pytest.mark.parametrize("env_id", ["MiniGolf-v0", "DoubleIntegrator-v0", "HazardPointMass-v0"])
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
