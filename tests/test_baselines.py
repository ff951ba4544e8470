"""REINFORCE/GPOMDP, PGPE and the parametric policies: hand computations, variance, learning, SB3 conformance."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy

import lipsafe  # noqa: F401
from lipsafe import PGPE, REINFORCE, SafetyMetricsCallback
from lipsafe.common.episodic import Episode, pad_episodes
from lipsafe.pgpe import centered_ranks, pgpe_gradients
from lipsafe.policies import GaussianPolicy, LinearPolicy, RBFPolicy
from lipsafe.reinforce import gpomdp_gradient, reinforce_gradient

OBS = spaces.Box(-1.0, 1.0, (2,), np.float32)
ACT = spaces.Box(-2.0, 2.0, (1,), np.float32)
STABLE_GAIN = {"initial_gain": [[-0.2, -0.8]], "bias": False}  # stabilises the double integrator, far from LQR


# ---------------------------------------------------------------- policies
def test_linear_policy_acts_in_env_units_and_clips():
    policy = LinearPolicy(OBS, ACT, initial_gain=[[3.0, -1.0]])
    actions, _ = policy.predict(np.array([[0.1, 0.2], [1.0, -1.0]], np.float32))
    np.testing.assert_allclose(actions[:, 0], [0.1, 2.0], rtol=1e-6)  # 0.3 − 0.2, and 4.0 clipped to 2
    flat = policy.get_flat()
    np.testing.assert_allclose(flat, [3.0, -1.0, 0.0])
    policy.set_flat(flat + 1.0)
    np.testing.assert_allclose(policy.get_flat(), [4.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="expected 3 parameters"):
        policy.set_flat(np.zeros(2))
    with pytest.raises(ValueError, match="initial_gain must have shape"):
        LinearPolicy(OBS, ACT, initial_gain=[[1.0]])
    with pytest.raises(TypeError, match="1-D Box observation"):
        LinearPolicy(spaces.Discrete(3), ACT)


def test_rbf_features_on_a_grid_equal_eq_1_19():
    space = spaces.Box(0.0, 2.0, (1,), np.float32)
    policy = RBFPolicy(space, ACT, n_centres=3)  # centres 0, 1, 2; width = spacing = 1
    features = policy.features(th.tensor([[1.0], [0.5]]))
    expected = [[math.exp(-0.5), 1.0, math.exp(-0.5)], [math.exp(-0.125), math.exp(-0.125), math.exp(-1.125)]]
    np.testing.assert_allclose(features.numpy(), expected, rtol=1e-6)
    assert RBFPolicy(OBS, ACT, n_centres=[2, 3]).features(th.zeros(1, 2)).shape == (1, 6)
    with pytest.raises(ValueError, match="unbounded, so pass low= and high="):
        RBFPolicy(spaces.Box(-np.inf, np.inf, (1,)), ACT)


def test_gaussian_log_prob_matches_torch_distributions():
    policy = GaussianPolicy(OBS, ACT, mean_policy_kwargs={"initial_gain": [[1.0, 2.0]]}, log_std_init=-0.5)
    obs, actions = th.tensor([[0.1, 0.3], [-0.2, 0.4]]), th.tensor([[0.5], [-1.0]])
    mean = obs @ th.tensor([[1.0], [2.0]])
    expected = th.distributions.Normal(mean, math.exp(-0.5)).log_prob(actions).sum(dim=-1)
    th.testing.assert_close(policy.log_prob(obs, actions), expected)


# ---------------------------------------------------------------- estimators, by hand
def test_reinforce_peters_baseline_by_hand():
    """Two one-step episodes, one parameter: g = 1, 2; R = 3, 5; b = (1·3 + 4·5)/5 = 4.6."""
    grads = th.tensor([[[1.0]], [[2.0]]])
    rewards, mask = th.tensor([[3.0], [5.0]]), th.ones(2, 1)
    gradient, baseline = reinforce_gradient(grads, rewards, mask, gamma=0.9, baseline="peters")
    assert float(baseline[0]) == pytest.approx(4.6)
    assert float(gradient[0]) == pytest.approx((1 * (3 - 4.6) + 2 * (5 - 4.6)) / 2)
    gradient, _ = reinforce_gradient(grads, rewards, mask, gamma=0.9, baseline="average")
    assert float(gradient[0]) == pytest.approx((1 * (3 - 4) + 2 * (5 - 4)) / 2)
    gradient, _ = reinforce_gradient(grads, rewards, mask, gamma=0.9, baseline="none")
    assert float(gradient[0]) == pytest.approx((3 + 10) / 2)


def _loop_gpomdp(grads, rewards, lengths, gamma, peters):
    """GPOMDP with the per-timestep, per-component Peters baseline, written as plain loops; an episode
    that has ended is absorbing (reward 0, score sum frozen at its last step)."""
    n, _, p = grads.shape
    horizon = max(lengths)
    cumulative = np.zeros((n, horizon, p))
    reward = np.zeros((n, horizon))
    for i in range(n):
        for k in range(horizon):
            cumulative[i, k] = grads[i, : min(k, lengths[i] - 1) + 1].sum(axis=0)
            reward[i, k] = gamma**k * rewards[i, k] if k < lengths[i] else 0.0
    baseline = np.zeros((horizon, p))
    for k in range(horizon):
        for h in range(p):
            num = sum(cumulative[i, k, h] ** 2 * reward[i, k] for i in range(n))
            den = sum(cumulative[i, k, h] ** 2 for i in range(n))
            baseline[k, h] = num / den if (peters and den > 0) else 0.0
    gradient = np.zeros(p)
    for i in range(n):
        for k in range(horizon):
            gradient += cumulative[i, k] * (reward[i, k] - baseline[k])
    return gradient / n, baseline


def test_gpomdp_baseline_keeps_the_signal_of_ending_early():
    """Constant reward per step: only the episode lengths differ. A baseline over the surviving episodes
    alone would cancel every term; with ended episodes absorbing, the gradient favours the short one."""
    grads = th.zeros(2, 3, 1)
    grads[0, 0, 0], grads[1, 0, 0] = 1.0, -1.0  # episode 0 took the "+" action first
    rewards = -th.ones(2, 3)
    mask = th.tensor([[1.0, 0, 0], [1.0, 1, 1]])  # episode 0 ended after one step
    gradient, _ = gpomdp_gradient(grads, rewards, mask, 1.0, "peters")
    assert gradient.item() > 0


def test_gpomdp_per_timestep_baseline_with_padding_equals_the_loops(rng):
    lengths = [3, 1, 2]
    grads = rng.normal(size=(3, 3, 2))
    rewards = rng.normal(size=(3, 3))
    mask = np.zeros((3, 3))
    for i, length in enumerate(lengths):
        mask[i, :length] = 1
        grads[i, length:] = 99.0  # padding must not leak into anything
        rewards[i, length:] = 99.0
    for peters in (True, False):
        expected_gradient, expected_baseline = _loop_gpomdp(grads, rewards, lengths, 0.9, peters)
        gradient, baseline = gpomdp_gradient(
            th.as_tensor(grads), th.as_tensor(rewards), th.as_tensor(mask), 0.9, "peters" if peters else "none"
        )
        np.testing.assert_allclose(gradient.numpy(), expected_gradient, rtol=1e-10)
        np.testing.assert_allclose(baseline.numpy(), expected_baseline, rtol=1e-10, atol=1e-12)


def test_zero_over_zero_baseline_is_zero():
    grads = th.zeros(2, 2, 1)  # no gradient signal: Σ g² = 0
    gradient, baseline = gpomdp_gradient(grads, th.ones(2, 2), th.ones(2, 2), 0.9, "peters")
    assert th.equal(baseline, th.zeros(2, 1)) and th.equal(gradient, th.zeros(1, dtype=th.float64))
    with pytest.raises(ValueError, match="baseline must be"):
        reinforce_gradient(grads, th.ones(2, 2), th.ones(2, 2), 0.9, "median")


def test_peters_baseline_lowers_the_variance_of_the_estimate():
    """Same episodes, two estimators: over 30 batches the Peters baseline's estimates vary less."""
    model = REINFORCE(
        "LinearPolicy",
        "DoubleIntegrator-v0",
        seed=0,
        policy_kwargs={"mean_policy_kwargs": STABLE_GAIN, "log_std_init": -1.0},
    )
    _, callback = model._setup_learn(10**6, None)
    estimates = {"peters": [], "none": []}
    for _ in range(30):
        episodes = model.run_episodes(callback, 5, model._sample, random=True)
        obs, actions, rewards, mask = pad_episodes(episodes)
        n, horizon = rewards.shape
        grads = model.step_gradients(
            th.as_tensor(obs.reshape(n * horizon, -1)), th.as_tensor(actions.reshape(n * horizon, -1))
        ).reshape(n, horizon, -1)
        for baseline in estimates:
            estimate, _ = gpomdp_gradient(grads, th.as_tensor(rewards), th.as_tensor(mask), 0.99, baseline)
            estimates[baseline].append(estimate.numpy())
    variance = {name: np.var(np.stack(values), axis=0).sum() for name, values in estimates.items()}
    assert variance["peters"] < 0.5 * variance["none"], variance


def test_step_gradients_match_autograd_row_by_row():
    model = REINFORCE("LinearPolicy", "DoubleIntegrator-v0", seed=0, policy_kwargs={"log_std_init": -0.3})
    obs, actions = th.randn(4, 2), th.randn(4, 1)
    fast = model.step_gradients(obs, actions)
    for i in range(4):
        model.policy.zero_grad()
        model.policy.log_prob(obs[i : i + 1], actions[i : i + 1]).sum().backward()
        slow = th.cat([p.grad.reshape(-1) for p in model.policy.parameters()])
        th.testing.assert_close(fast[i], slow)


def test_pgpe_symmetric_update_by_hand():
    epsilon = np.array([[1.0, 0.0], [0.0, 2.0]])
    fitness = np.array([[3.0, 1.0], [4.0, 4.0]])  # R⁺, R⁻ per pair; baseline b = 3
    g_center, g_stdev = pgpe_gradients(epsilon, fitness, np.ones(2), symmetric=True)
    np.testing.assert_allclose(g_center, [0.5, 0.0])  # mean of ε (R⁺ − R⁻)/2
    np.testing.assert_allclose(g_stdev, [-0.5, 2.0])  # mean of ((R⁺+R⁻)/2 − b)(ε² − σ²)/σ
    g_center, g_stdev = pgpe_gradients(epsilon, np.array([1.0, 3.0]), np.ones(2), symmetric=False)
    np.testing.assert_allclose(g_center, [-0.5, 1.0])  # mean of (R − b) ε with b = 2
    np.testing.assert_allclose(g_stdev, [-0.5, 2.0])  # mean of (R − b)(ε² − σ²)/σ
    np.testing.assert_allclose(centered_ranks(np.array([3.0, 1.0, 2.0])), [0.5, -0.5, 0.0])


def test_pgpe_caps_the_stdev_change_and_counts_perturbed_actions():
    model = PGPE("LinearPolicy", "DoubleIntegrator-v0", seed=0, pop_size=4, stdev_learning_rate=100.0)
    before = model.stdev.copy()
    _, callback = model._setup_learn(10**6, None)
    assert model._learn_iteration(callback)  # one generation
    ratio = np.abs(model.stdev - before) / before
    assert ratio.max() <= 0.2 + 1e-12 and ratio.max() > 0.1  # the cap bound the step
    safety = SafetyMetricsCallback(csv_path=None)
    model.learn(200, callback=safety)
    assert safety.summary()["random_actions"] == model.num_timesteps  # every perturbed-episode action


def test_pgpe_common_random_numbers_evaluate_a_pair_from_the_same_starts():
    starts = []
    model = PGPE("LinearPolicy", "DoubleIntegrator-v0", seed=0, pop_size=4)
    original = model._fitness

    def spy(parameters, callback, env_seed):
        value = original(parameters, callback, env_seed)
        starts.append(env_seed)
        return value

    model._fitness = spy
    model.learn(200)
    assert starts[0] == starts[1] and starts[2] == starts[3] and starts[0] != starts[2]


# ---------------------------------------------------------------- learning on the double integrator
def _gain_distance(gain, env):
    return float(np.linalg.norm(gain.reshape(1, 2) + env.unwrapped.optimal_gain(0.99)))


@pytest.mark.parametrize("algo", ["reinforce", "pgpe"])
def test_learning_moves_the_gain_toward_lqr_and_improves_the_return(algo):
    env = gym.make("DoubleIntegrator-v0")
    if algo == "pgpe":
        model = PGPE(
            "LinearPolicy",
            "DoubleIntegrator-v0",
            seed=0,
            policy_kwargs=STABLE_GAIN,
            center_learning_rate=0.01,
            stdev_init=0.05,
        )
        gain = model.policy.get_flat
    else:
        model = REINFORCE(
            "LinearPolicy",
            "DoubleIntegrator-v0",
            seed=0,
            learning_rate=0.01,
            policy_kwargs={"mean_policy_kwargs": STABLE_GAIN, "log_std_init": -1.0},
        )
        gain = model.policy.mean.get_flat
    env.reset(seed=5)
    start_gap = _gain_distance(gain(), env)
    before, _ = evaluate_policy(model, env, n_eval_episodes=30)
    model.learn(10_000)
    env.reset(seed=5)
    after, _ = evaluate_policy(model, env, n_eval_episodes=30)
    assert after > before + 0.5
    assert _gain_distance(gain(), env) < 0.8 * start_gap


# ---------------------------------------------------------------- SB3 conformance
@pytest.mark.parametrize("algo", [REINFORCE, PGPE])
def test_save_load_determinism_tensorboard_and_eval_callback(algo, tmp_path):
    kwargs = {"seed": 3, "policy_kwargs": {"mean_policy_kwargs": STABLE_GAIN} if algo is REINFORCE else STABLE_GAIN}
    if algo is PGPE:
        kwargs["pop_size"] = 4
    runs = [algo("LinearPolicy", "DoubleIntegrator-v0", **kwargs).learn(400) for _ in range(2)]
    flat = [m.policy.get_flat() for m in runs]
    np.testing.assert_array_equal(flat[0], flat[1])

    model = algo("LinearPolicy", "DoubleIntegrator-v0", tensorboard_log=str(tmp_path), **kwargs)
    callback = EvalCallback(gym.make("DoubleIntegrator-v0"), eval_freq=100, n_eval_episodes=2)
    model.learn(400, callback=callback)
    assert (tmp_path / f"{algo.__name__}_1").is_dir()
    assert callback.last_mean_reward > -np.inf
    assert "rollout/ep_rew_mean" in model.logger.name_to_value or model.ep_info_buffer

    obs = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = algo.load(tmp_path / "model", env=gym.make("DoubleIntegrator-v0"))
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps > model.num_timesteps


@pytest.mark.parametrize("algo", [REINFORCE, PGPE])
def test_unsupported_spaces_and_bad_arguments(algo):
    with pytest.raises(AssertionError, match="Box"):
        algo("LinearPolicy", "CartPole-v1")
    env = gym.make("DoubleIntegrator-v0")
    env.observation_space = spaces.Discrete(3)
    with pytest.raises(TypeError, match="1-D Box observation"):
        algo("LinearPolicy", env)
    bad = {"n_episodes": 0} if algo is REINFORCE else {"pop_size": 3}
    with pytest.raises(ValueError, match=next(iter(bad))):
        algo("LinearPolicy", "DoubleIntegrator-v0", **bad)


def test_pad_episodes_masks_the_padding():
    short = Episode([np.zeros(2)], [np.ones(1)], [1.0])
    long = Episode([np.zeros(2)] * 3, [np.ones(1)] * 3, [1.0, 2.0, 3.0])
    obs, actions, rewards, mask = pad_episodes([short, long])
    assert obs.shape == (2, 3, 2) and actions.shape == (2, 3, 1)
    np.testing.assert_array_equal(mask, [[1, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(rewards, [[1, 0, 0], [1, 2, 3]])


def test_reinforce_with_two_envs_collects_complete_episodes():
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("DoubleIntegrator-v0", n_envs=2, seed=0)
    model = REINFORCE("LinearPolicy", env, seed=0, n_episodes=3, policy_kwargs={"mean_policy_kwargs": STABLE_GAIN})
    _, callback = model._setup_learn(10**6, None)
    episodes = model.run_episodes(callback, 3, model._sample, random=True)
    assert len(episodes) == 3 and all(len(e.rewards) == 50 for e in episodes)  # 50-step time limit
    before = model.random_actions
    model.learn(400)
    assert model.random_actions - before == model.num_timesteps >= 400  # every sampled action counts
