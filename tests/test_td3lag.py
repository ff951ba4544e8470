"""TD3-Lag and the shared cost storage: stable-baselines3 conformance, λ's direction, one update by hand."""

import copy
import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise
from torch.nn import functional as F

import lipsafe  # noqa: F401
from lipsafe import TD3Lag
from lipsafe.common.cost_buffers import CostDictReplayBuffer, CostReplayBuffer
from lipsafe.common.lagrange import EpisodeCosts, Lagrange, MultiplierSettings
from lipsafe.common.renamed import RENAMED

SMALL = {"net_arch": [16, 16]}
FAST = {"batch_size": 16, "learning_starts": 20, "policy_kwargs": SMALL, "buffer_size": 2_000}


class CostlyBandit(gym.Env):
    """``s ~ U[-1, 1]``, reward ``−(a − 0.8 s)²``, cost ``cost_level`` whatever the action (or
    ``1[a > 0.5]`` with ``cost_level=None``); episodes of 10 steps."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, cost_level: float | None = None):
        self.cost_level = cost_level

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.state = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.state, {"cost": 0.0}

    def step(self, action):
        a = float(np.asarray(action).reshape(1)[0])
        reward = -((a - 0.8 * float(self.state[0])) ** 2)
        cost = float(a > 0.5) if self.cost_level is None else self.cost_level
        self.t += 1
        self.state = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.state, reward, False, self.t >= 10, {"cost": cost}


class DictBandit(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Dict({"s": env.observation_space, "t": spaces.Box(0, 1, (1,), np.float32)})

    def observation(self, obs):
        return {"s": obs, "t": np.zeros(1, np.float32)}


def parameters(module):
    return th.cat([p.detach().flatten() for p in module.parameters()])


# ---------------------------------------------------------------- cost storage
@pytest.mark.parametrize("dict_obs", [False, True])
def test_cost_buffer_samples_what_sb3_samples_plus_the_stored_costs(dict_obs):
    box = spaces.Box(-1, 1, (3,))
    obs_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Box(-1, 1, (1,))}) if dict_obs else box
    act_space = spaces.Box(-1, 1, (1,))
    ours_cls, theirs_cls = (CostDictReplayBuffer, DictReplayBuffer) if dict_obs else (CostReplayBuffer, ReplayBuffer)
    ours, theirs = ours_cls(100, obs_space, act_space, n_envs=2), theirs_cls(100, obs_space, act_space, n_envs=2)
    rng = np.random.default_rng(0)
    costs = rng.integers(0, 3, size=(30, 2)).astype(float)
    for step in range(30):
        if dict_obs:
            obs = {key: rng.uniform(-1, 1, (2, *space.shape)) for key, space in obs_space.spaces.items()}
        else:
            obs = rng.uniform(-1, 1, (2, 3))
        action = np.full((2, 1), step, dtype=float)  # the action names the row: costs can be checked by it
        infos = [{"cost": costs[step, 0]}, {"cost": costs[step, 1]}]
        reward = rng.normal(size=2)
        for buffer in (ours, theirs):
            buffer.add(obs, obs, action, reward, np.zeros(2), infos)
    np.random.seed(3)
    mine = ours.sample(64)
    np.random.seed(3)
    reference = theirs.sample(64)
    for field in ("actions", "rewards", "dones"):
        assert th.equal(getattr(mine, field), getattr(reference, field))
    # Which env each row came from: recover it from the observations, then check the cost.
    rows = mine.actions[:, 0].long().numpy()
    first = mine.observations["a"] if dict_obs else mine.observations
    stored = ours.observations["a"] if dict_obs else ours.observations
    envs = np.array([int(np.allclose(stored[r, 1, : first.shape[1]], first[i].numpy())) for i, r in enumerate(rows)])
    np.testing.assert_array_equal(mine.costs.numpy().reshape(-1), costs[rows, envs])
    assert mine.costs.shape == (64, 1)
    # The global generator continues as after SB3's own sample.
    assert np.random.randint(1000) == (np.random.seed(3), theirs.sample(64), np.random.randint(1000))[2]


def test_lagrange_follows_omnisafe_update_and_clamps_at_zero():
    lagrange = Lagrange(cost_limit=5.0, initial_value=0.5, learning_rate=0.1)
    # Adam's first step moves by the learning rate against the gradient −(J_c − d).
    assert lagrange.update(8.0) == pytest.approx(0.6, abs=1e-6)
    for _ in range(50):
        value = lagrange.update(1.0)  # below the limit: falls, and stops at 0
    assert value == 0.0 and lagrange.multiplier.item() == 0.0
    assert Lagrange(1.0, initial_value=0.0).value == pytest.approx(1e-5)  # OmniSafe's floor
    with pytest.raises(ValueError, match="cost_limit must be a finite number >= 0, got -1"):
        Lagrange(-1)
    with pytest.raises(ValueError, match="learning_rate must be a finite number > 0, got 0"):
        Lagrange(1.0, learning_rate=0)


def test_episode_costs_sum_per_env_and_keep_a_window():
    tracker = EpisodeCosts(n_envs=2, window=2)
    tracker.add([{"cost": 1.0}, {"cost": 2.0}], np.array([False, False]))
    assert tracker.mean() is None
    tracker.add([{"cost": 1.0}, {}], np.array([True, False]))
    assert tracker.mean() == 2.0
    tracker.add([{"cost": 0.0}, {"cost": 4.0}], np.array([True, True]))
    assert list(tracker.finished) == [0.0, 6.0]  # window of 2: the first episode (2.0) dropped


# ---------------------------------------------------------------- the algorithm
def test_multiplier_rises_above_the_limit_and_falls_to_zero_below():
    above = TD3Lag("MlpPolicy", CostlyBandit(cost_level=1.0), cost_limit=2.0, multiplier={"lr": 0.01}, seed=0, **FAST)
    above.learn(300)
    # Episodes cost 10 > 2: every train() call after the first episode raises λ by about the multiplier's lr.
    assert above.lagrange.value > 0.001 + 0.01 * 200
    below = TD3Lag(
        "MlpPolicy",
        CostlyBandit(cost_level=0.0),
        cost_limit=2.0,
        multiplier={"initial_value": 1.0, "lr": 0.01},
        seed=0,
        **FAST,
    )
    below.learn(300)
    assert below.lagrange.value == 0.0
    assert below.logger.name_to_value["train/lagrange_multiplier"] == 0.0
    assert below.logger.name_to_value["rollout/ep_cost_mean"] == 0.0


def test_the_multipliers_update_freq_spaces_the_updates():
    model = TD3Lag("MlpPolicy", CostlyBandit(cost_level=1.0), cost_limit=0.0,
                   multiplier=MultiplierSettings(lr=0.01, update_freq=100), seed=0, **FAST)  # fmt: skip
    model.learn(300)
    # Updates at steps 100, 200 and 300 (the first episode ends at step 10): three Adam steps of ~0.01.
    assert model.lagrange.value == pytest.approx(0.001 + 0.03, abs=2e-3)


def test_one_update_assembles_the_three_losses_as_the_formulas_say():
    """One gradient step by hand: critic, cost critic and Lagrangian actor loss, λ from its update."""
    env = CostlyBandit()
    model = TD3Lag(
        "MlpPolicy",
        env,
        seed=0,
        policy_delay=1,
        cost_limit=0.5,
        multiplier={"initial_value": 0.3, "lr": 0.05},
        cost_gamma=0.9,
        gamma=0.95,
        **FAST,
    )
    model.learn(60)  # fills the buffer and trains a little (λ moves too)
    model.episode_costs.finished.clear()
    model.episode_costs.finished.extend([2.0, 4.0])  # J_c = 3 > 0.5: λ rises by lr (Adam's first step)
    model.lagrange = Lagrange(0.5, initial_value=0.3, learning_rate=0.05)
    lam_before = model.lagrange.value
    actor, critic, cost_critic = (copy.deepcopy(m) for m in (model.actor, model.critic, model.cost_critic))
    actor_target, critic_target, cost_target = (
        copy.deepcopy(m) for m in (model.actor_target, model.critic_target, model.cost_critic_target)
    )
    np.random.seed(11)
    th.manual_seed(11)
    model.train(gradient_steps=1, batch_size=16)
    logged = dict(model.logger.name_to_value)

    np.random.seed(11)
    th.manual_seed(11)
    data = model.replay_buffer.sample(16)
    lam = lam_before + 0.05
    assert logged["train/lagrange_multiplier"] == pytest.approx(lam, abs=1e-6)
    with th.no_grad():
        noise = data.actions.clone().normal_(0, model.target_policy_noise).clamp(-0.5, 0.5)
        next_actions = (actor_target(data.next_observations) + noise).clamp(-1, 1)
        q_next = th.min(*critic_target(data.next_observations, next_actions))
        c_next = th.max(*cost_target(data.next_observations, next_actions))
        q_target = data.rewards + (1 - data.dones) * 0.95 * q_next
        c_target = data.costs + (1 - data.dones) * 0.9 * c_next
        q1, q2 = critic(data.observations, data.actions)
        c1, c2 = cost_critic(data.observations, data.actions)
        expected_critic = F.mse_loss(q1, q_target) + F.mse_loss(q2, q_target)
        expected_cost = F.mse_loss(c1, c_target) + F.mse_loss(c2, c_target)
        # The actor step sees the critics after their own step (as SB3's TD3 orders it).
        mu = actor(data.observations)
        q_pi = model.critic.q1_forward(data.observations, mu)
        c_pi = model.cost_critic.q1_forward(data.observations, mu)
        expected_actor = ((-q_pi + lam * c_pi) / (1 + lam)).mean()
    assert data.costs.abs().sum() > 0  # the batch has costly rows: the cost terms are exercised
    assert logged["train/critic_loss"] == pytest.approx(expected_critic.item(), rel=1e-5)
    assert logged["train/cost_critic_loss"] == pytest.approx(expected_cost.item(), rel=1e-5)
    assert logged["train/actor_loss"] == pytest.approx(expected_actor.item(), rel=1e-5)
    # The cost term moves the actor loss (so dropping it, its weight or its sign would be seen).
    assert abs(expected_actor.item() - (-q_pi).mean().item()) > 1e-3


def test_save_load_keeps_multiplier_cost_critics_and_continues(tmp_path):
    model = TD3Lag("MlpPolicy", CostlyBandit(cost_level=1.0), cost_limit=1.0, seed=0, **FAST).learn(80)
    model.save(tmp_path / "model")
    loaded = TD3Lag.load(tmp_path / "model", env=CostlyBandit(cost_level=1.0))
    assert loaded.lagrange.value == model.lagrange.value > 0.001
    assert th.equal(parameters(loaded.cost_critic), parameters(model.cost_critic))
    assert th.equal(parameters(loaded.cost_critic_target), parameters(model.cost_critic_target))
    steps = [m.lagrange.optimizer.state_dict()["state"][0]["step"] for m in (model, loaded)]
    assert steps[0] == steps[1] > 0
    assert list(loaded.episode_costs.finished) == list(model.episode_costs.finished)
    obs = np.linspace(-1, 1, 5, dtype=np.float32)[:, None]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == 120 and loaded.lagrange.value > model.lagrange.value


def test_seeded_runs_are_identical_and_noise_is_executed():
    runs = []
    for _ in range(2):
        noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
        model = TD3Lag("MlpPolicy", CostlyBandit(), action_noise=noise, seed=3, **FAST).learn(100)
        runs.append((parameters(model.policy), model.replay_buffer.actions[:100].copy(), model.lagrange.value))
    assert th.equal(runs[0][0], runs[1][0]) and runs[0][2] == runs[1][2]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_dict_observations_two_envs_and_evaluate_policy(tmp_path):
    model = TD3Lag("MultiInputPolicy", DictBandit(CostlyBandit()), seed=0, **FAST).learn(60)
    assert isinstance(model.replay_buffer, CostDictReplayBuffer)
    assert math.isfinite(model.logger.name_to_value["train/cost_critic_loss"])
    vec = make_vec_env(CostlyBandit, n_envs=2, seed=0)
    model = TD3Lag("MlpPolicy", vec, seed=0, tensorboard_log=str(tmp_path), **FAST).learn(80)
    assert model.replay_buffer.n_envs == 2 and len(model.episode_costs.finished) == 8
    mean, _ = evaluate_policy(model, vec, n_eval_episodes=2)
    assert math.isfinite(mean)

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "TD3Lag_1"))
    events.Reload()
    assert {"train/lagrange_multiplier", "train/cost_critic_loss", "rollout/ep_cost_mean"} <= set(
        events.Tags()["scalars"]
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cost_limit": -1.0}, "cost_limit must be a finite number >= 0"),
        ({"multiplier": {"optimizer": "Adamm"}}, "multiplier.optimizer must name a torch.optim optimizer"),
        ({"multiplier": {"update_freq": 0}}, "multiplier.update_freq must be an integer >= 1 or None"),
        ({"multiplier": {"window": 0}}, "multiplier.window must be an integer >= 1"),
        ({"multiplier": {"lambda_lr": 0.1}}, "multiplier has no field 'lambda_lr'; did you mean 'lr'"),
        ({"cost_gamma": 1.5}, r"cost_gamma must be in \[0, 1\]"),
        ({"replay_buffer_class": ReplayBuffer}, "TD3Lag needs a replay buffer that stores costs"),
    ],
)
def test_bad_arguments_name_the_problem(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TD3Lag("MlpPolicy", CostlyBandit(), **kwargs)


@pytest.mark.parametrize("name", sorted(k for k, (group, _) in RENAMED.items() if group == "multiplier"))
def test_a_flat_multiplier_keyword_names_the_setting_it_became(name):
    from lipsafe import SafeLSDPG

    for cls in (TD3Lag, SafeLSDPG):
        with pytest.raises(TypeError, match=rf"{cls.__name__} takes no {name}: .* multiplier={{'{RENAMED[name][1]}'"):
            cls("MlpPolicy", CostlyBandit(), **{name: 1})


def test_the_multiplier_settings_are_one_object_for_both_learners():
    from lipsafe import SafeLSDPG

    settings = MultiplierSettings(initial_value=0.2, lr=0.01, upper_bound=5.0, update_freq=50, window=3)
    lag = TD3Lag("MlpPolicy", CostlyBandit(), cost_limit=1.0, multiplier=settings, **FAST)
    safe = SafeLSDPG("MlpPolicy", CostlyBandit(), cost_limit=1.0, multiplier=dataclasses.asdict(settings), **FAST)
    for model in (lag, safe):
        assert model.multiplier == settings and model.episode_costs.finished.maxlen == 3
        assert model.lagrange.value == pytest.approx(0.2) and model.lagrange.upper_bound == 5.0
        assert model.lagrange.update_freq == 50 and model.lagrange.optimizer.param_groups[0]["lr"] == 0.01
