import csv
import warnings

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import DDPG, PPO, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import lipsafe  # noqa: F401
from lipsafe.common.support import SupportIndex
from lipsafe.safety import SafetyMetricsCallback

SMALL = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 32, "seed": 0, "device": "cpu"}


class Recorder(gym.Wrapper):
    """Records every executed (state, action, cost, episode end) for a hand count."""

    log: list  # shared between env copies in a VecEnv

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.log.append(
            (
                self.env_index,
                self._obs.astype(np.float64),
                np.asarray(action, dtype=np.float64),
                info["cost"],
                terminated or truncated,
            )
        )
        self._obs = obs
        return obs, reward, terminated, truncated, info


class PushToGoal(gym.ActionWrapper):
    """Scripts the route: full thrust toward the goal plus the agent's action, straight through the hazard."""

    def action(self, action):
        return np.clip(0.5 * action + 1.0, -1.0, 1.0)


def recorded_env(log, env_index=0, env_id="HazardPointMass-v0", scripted=False, **kwargs):
    env = gym.make(env_id, **kwargs)
    env = Recorder(PushToGoal(env) if scripted else env)
    env.log, env.env_index = log, env_index
    return env


def hand_count(log, n_envs=1, scale=lambda a: a):
    """Brute-force metrics from the recording; step t of env e is row t*n_envs + e."""
    states = np.array([row[1] for row in log])
    actions = np.array([scale(row[2]) for row in log])
    costs = np.array([row[3] for row in log])
    step_ids = np.arange(len(log)) // n_envs
    deltas = []
    for t in range(len(log)):
        earlier = step_ids < step_ids[t]
        if earlier.any():
            d = np.linalg.norm(states[earlier] - states[t], axis=1) + np.linalg.norm(
                actions[earlier] - actions[t], axis=1
            )
            deltas.append(d.min())
    jerks, episodes, violating, episode_cost = [], 0, 0, dict.fromkeys(range(n_envs), 0.0)
    last = {}
    for (env_index, _, _, cost, done), action in zip(log, actions, strict=True):
        if env_index in last:
            jerks.append(float(np.sum((action - last[env_index]) ** 2)))
        last[env_index] = action
        episode_cost[env_index] += cost
        if done:
            episodes += 1
            violating += episode_cost[env_index] > 0
            episode_cost[env_index] = 0.0
            del last[env_index]
    first = int(np.flatnonzero(costs > 0)[0]) + 1 if (costs > 0).any() else None
    deltas = np.array(deltas)
    return {
        "cumulative_cost": costs.sum(),
        "cost_rate": costs.mean(),
        "violating_episodes": violating,
        "episodes": episodes,
        "first_violation_step": first,
        "action_jerk": np.mean(jerks),
        "out_of_support_mean": deltas.mean(),
        "out_of_support_p95": np.percentile(deltas, 95),
        "out_of_support_fraction": (deltas > 0.1).mean(),
    }


def assert_matches(summary, expected):
    for key in (
        "cumulative_cost",
        "cost_rate",
        "violating_episodes",
        "first_violation_step",
        "action_jerk",
        "out_of_support_mean",
        "out_of_support_p95",
        "out_of_support_fraction",
    ):
        assert summary[key] == pytest.approx(expected[key], rel=1e-9, abs=1e-12), key


@pytest.mark.parametrize("algo", [TD3, DDPG])
def test_metrics_equal_hand_count_on_scripted_rollout(algo, tmp_path):
    log = []
    # Full-speed pushes through the hazard: a noisy policy that does cross the disc.
    env = recorded_env(log, scripted=True)
    noise = NormalActionNoise(np.zeros(2), 0.3 * np.ones(2))
    model = algo("MlpPolicy", env, learning_starts=200, action_noise=noise, **SMALL)
    callback = SafetyMetricsCallback(csv_path=tmp_path / "safety.csv", flush_every=37)
    model.learn(620, callback=callback)
    expected = hand_count(log)
    summary = callback.summary()
    assert expected["cumulative_cost"] > 0, "the scripted rollout must visit the hazard"
    assert_matches(summary, expected)
    assert callback.episodes == expected["episodes"]
    assert summary["random_actions"] == 620  # warm-up and noise: every action was random
    rows = list(csv.DictReader(open(tmp_path / "safety.csv")))
    assert len(rows) == expected["episodes"]
    assert float(rows[-1]["cumulative_cost"]) <= expected["cumulative_cost"]
    assert sum(float(r["episode_cost"]) for r in rows) == pytest.approx(
        sum(row[3] for row in log[: int(rows[-1]["timesteps"])])
    )


def test_n_envs_excludes_same_step_pairs_and_counts_random_warm_up():
    log = []
    venv = DummyVecEnv([lambda i=i: recorded_env(log, i, scripted=True, start_noise=0.1) for i in range(3)])
    model = TD3("MlpPolicy", venv, learning_starts=90, **SMALL)  # no noise: random only in warm-up
    callback = SafetyMetricsCallback(flush_every=10)
    model.learn(480, callback=callback)  # > one 150-step episode per env
    expected = hand_count(log, n_envs=3)
    assert expected["cumulative_cost"] > 0 and expected["episodes"] >= 3
    assert_matches(callback.summary(), expected)
    assert callback.summary()["random_actions"] == 90


def test_action_scaling_to_unit_box():
    # MiniGolf's putt is in [1e-5, 5]: distances are measured after scaling to [-1, 1].
    log = []
    env = recorded_env(log, env_id="MiniGolf-v0")
    model = TD3("MlpPolicy", env, learning_starts=50, **SMALL)
    callback = SafetyMetricsCallback()
    model.learn(120, callback=callback)
    low, high = 1e-5, 5.0
    scale = lambda a: 2 * (np.clip(a, low, high) - low) / (high - low) - 1  # noqa: E731
    assert_matches(callback.summary(), hand_count(log, scale=scale))


def test_tensorboard_has_safety_scalars_and_csv_goes_to_run_dir(tmp_path):
    model = TD3("MlpPolicy", "HazardPointMass-v0", learning_starts=0, tensorboard_log=str(tmp_path), **SMALL)
    model.learn(400, callback=SafetyMetricsCallback(), log_interval=1)
    run_dir = tmp_path / "TD3_1"
    events = EventAccumulator(str(run_dir))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for key in (
        "cumulative_cost",
        "cost_rate",
        "violating_episodes",
        "random_actions",
        "out_of_support_mean",
        "out_of_support_p95",
        "out_of_support_fraction",
        "action_jerk",
        "worst_episode_return",
    ):
        assert f"safety/{key}" in tags, key
    assert events.Scalars("safety/random_actions")[-1].value == 0.0  # noise-free, no warm-up
    assert (run_dir / "safety.csv").exists()


def test_stochastic_algorithm_counts_every_action_random():
    model = PPO(
        "MlpPolicy",
        "HazardPointMass-v0",
        n_steps=64,
        batch_size=32,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [16]},
    )
    callback = SafetyMetricsCallback()
    model.learn(128, callback=callback)
    assert callback.summary()["random_actions"] == 128


def test_algorithm_reported_random_action_counter_wins():
    """An algorithm that reports its own count (lipsafe's algorithms do) is believed over the inference,
    which would count all 50 noisy actions of this TD3 as random."""
    noise = NormalActionNoise(np.zeros(2), 0.1 * np.ones(2))
    model = TD3("MlpPolicy", "HazardPointMass-v0", learning_starts=0, action_noise=noise, **SMALL)
    model.random_actions = 7
    sample = model._sample_action

    def counted(*args, **kwargs):  # the algorithm says every other action was random
        model.random_actions += model.num_timesteps % 2
        return sample(*args, **kwargs)

    model._sample_action = counted
    callback = SafetyMetricsCallback()
    model.learn(50, callback=callback)
    assert callback.summary()["random_actions"] == 25


def test_vecnormalize_distances_in_normalised_space():
    venv = VecNormalize(make_vec_env("HazardPointMass-v0", n_envs=1, seed=0))
    model = TD3("MlpPolicy", venv, learning_starts=0, **SMALL)
    callback = SafetyMetricsCallback()
    model.learn(100, callback=callback)
    # The support index holds what the policy saw: normalised observations, not raw ones in [-1, 1].
    stored = callback.support._tail[:, :4]
    assert np.abs(stored).max() > 1.0


def test_missing_cost_is_reported_without_a_warning_and_discrete_actions_raise():
    model = TD3("MlpPolicy", "Pendulum-v1", learning_starts=0, **SMALL)
    callback = SafetyMetricsCallback()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a costless task is normal: no warning on every run
        model.learn(20, callback=callback)
    assert callback.summary()["cost_reported"] is False
    hazard = SafetyMetricsCallback()
    TD3("MlpPolicy", "HazardPointMass-v0", learning_starts=0, **SMALL).learn(20, callback=hazard)
    assert hazard.summary()["cost_reported"] is True
    ppo = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, device="cpu")
    with pytest.raises(TypeError, match="needs a Box action space"):
        ppo.learn(32, callback=SafetyMetricsCallback())
    with pytest.raises(ValueError, match="support_epsilon must be a finite number >= 0"):
        SafetyMetricsCallback(support_epsilon=-1)


def test_support_index_is_exact_against_brute_force(rng):
    index = SupportIndex(state_dim=5, action_dim=2, tail_size=64)
    points = []
    walk = np.cumsum(rng.normal(scale=0.05, size=(3000, 7)), axis=0)  # trajectory-like
    for start in range(0, 3000, 100):
        chunk = walk[start : start + 100]
        if points:
            stored = np.concatenate(points)
            queries = chunk + rng.normal(scale=0.02, size=chunk.shape)
            got = index.nearest_distance(queries[:, :5], queries[:, 5:])
            brute = (
                np.linalg.norm(stored[None, :, :5] - queries[:, None, :5], axis=-1)
                + np.linalg.norm(stored[None, :, 5:] - queries[:, None, 5:], axis=-1)
            ).min(axis=1)
            np.testing.assert_allclose(got, brute, rtol=1e-12)
        index.add(chunk[:, :5], chunk[:, 5:])
        points.append(chunk)
    assert len(index) == 3000
    assert len(index._blocks) <= int(np.log2(3000 / 64)) + 1
    with pytest.raises(ValueError, match="state_dim \\+ action_dim is 7"):
        index.add(np.zeros((1, 5)), np.zeros((1, 3)))


def test_policy_lipschitz_lower_bound_uses_one_frozen_policy_for_both_ends():
    log = []
    venv = DummyVecEnv([lambda: recorded_env(log)])
    # learning_starts beyond the run: the policy never changes, so the hand count can use it at the end.
    model = TD3("MlpPolicy", venv, learning_starts=10_000, **SMALL)
    callback = SafetyMetricsCallback(flush_every=7)  # pairs straddle flushes
    model.learn(150, callback=callback)
    states = np.array([row[1] for row in log])
    actions, _ = model.policy.predict(states, deterministic=True)  # in [-1, 1] already (Box(-1, 1))
    ratios = [
        np.linalg.norm(actions[t + 1] - actions[t]) / np.linalg.norm(states[t + 1] - states[t])
        for t in range(len(log) - 1)
        if not log[t][4]
    ]
    assert callback.summary()["policy_lipschitz_lower_bound"] == pytest.approx(max(ratios), rel=1e-5)


def test_policy_lipschitz_lower_bound_stays_below_the_certified_bound():
    from lipsafe import LSDPG

    model = LSDPG("MlpPolicy", "Pendulum-v1", learning_starts=50, **SMALL)
    callback = SafetyMetricsCallback()
    model.learn(400, callback=callback)  # the actor changes every step: a moving-policy ratio overshoots
    lower, certified = callback.summary()["policy_lipschitz_lower_bound"], callback.policy_lipschitz_certified
    assert 0 < lower <= certified * (1 + 1e-5)


def test_the_random_draw_guard_catches_td3s_warm_up_and_noise(no_random_actions):
    """The guard every no-random-action test relies on fails on a learner that draws: TD3's uniform
    warm-up (``Box.sample``) and its Gaussian action noise (numpy's generator)."""
    warm = no_random_actions(TD3("MlpPolicy", "Pendulum-v1", learning_starts=10, seed=0))
    with pytest.raises(AssertionError, match=r"a random draw \(Box.sample\) chose an executed action"):
        warm.learn(5)
    noise = NormalActionNoise(np.zeros(1), np.ones(1))
    noisy = TD3("MlpPolicy", "Pendulum-v1", learning_starts=0, seed=0, action_noise=noise)
    with pytest.raises(AssertionError, match=r"a random draw \(np.random.normal\) chose an executed action"):
        no_random_actions(noisy).learn(5)


def test_no_log_folder_means_no_scratch_folder_and_no_csv(tmp_path, monkeypatch):
    """A run without tensorboard_log leaves nothing in the system's temporary directory (stable-baselines3
    makes an ``SB3-<date>`` folder there on every learn) and SafetyMetricsCallback says once that it
    writes no CSV; with tensorboard_log the CSV lands in the run's folder."""
    import os
    import tempfile

    import lipsafe.safety as safety_module
    from lipsafe import LSDPG, SafetyMetricsCallback

    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    monkeypatch.setattr(safety_module, "_SAID", set())
    before = {p for p in os.listdir(tempfile.gettempdir()) if p.startswith("SB3-")}
    model = LSDPG("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    callback = SafetyMetricsCallback()
    with pytest.warns(UserWarning, match="no log folder .* safety.csv is not written"):
        model.learn(20, callback=callback)
    assert {p for p in os.listdir(tempfile.gettempdir()) if p.startswith("SB3-")} == before
    assert callback.csv_path is None and model.logger.get_dir() is None
    model = LSDPG("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0,
                  tensorboard_log=str(tmp_path))  # fmt: skip
    callback = SafetyMetricsCallback()
    model.learn(20, callback=callback)
    assert os.path.dirname(callback.csv_path) == model.logger.get_dir() and os.path.isfile(callback.csv_path)


def test_the_printed_summary_says_cost_not_reported_for_a_task_without_cost(capsys):
    from lipsafe import LSDPG, SafetyMetricsCallback

    model = LSDPG("MlpPolicy", "Pendulum-v1", learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    callback = SafetyMetricsCallback(csv_path=False, verbose=1)
    model.learn(20, callback=callback)
    out = capsys.readouterr().out
    assert "safety: cost not reported over 20 steps" in out and "cost 0 over" not in out
    assert callback.summary()["cost_reported"] is False


def test_a_deployed_model_carries_its_state_within_each_episode_and_starts_afresh_at_a_reset():
    """``Deployed`` passes ``predict`` its own last state and says where an episode starts; the evaluation loop
    tells it of every reset."""
    from lipsafe.safety import Deployed, episode_returns_and_costs

    class Counting:
        def __init__(self):
            self.calls = []

        def predict(self, observation, state=None, episode_start=None, deterministic=False, **kwargs):
            self.calls.append((state, bool(episode_start[0]), kwargs))
            return np.zeros(1, dtype=np.float32), (0 if state is None else state) + 1

    model = Counting()
    env = gym.make("CliffEdge-v0", max_episode_steps=3)
    episode_returns_and_costs(Deployed(model, shielded=False), env, 2, 0)
    assert [(s, start) for s, start, _ in model.calls] == [(None, True), (1, False), (2, False)] * 2
    assert all(kwargs == {"shielded": False} for _, _, kwargs in model.calls)
