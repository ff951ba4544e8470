"""LSDPG: stable-baselines3 conformance, no random action, the neighbour terms against hand computations."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch.nn import functional as F

import lipsafe  # noqa: F401
from lipsafe import LSDPG, NeighbourDictReplayBuffer, SafetyMetricsCallback
from lipsafe.common.buffers import NeighbourReplayBufferSamples
from lipsafe.common.precision import matmul_precision
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.batch import Batch

SMALL = {"net_arch": [32, 32]}
FAST = {"batch_size": 32, "learning_starts": 20, "policy_kwargs": SMALL, "buffer_size": 5_000}


class TrackingEnv(gym.Env):
    """A contextual bandit: state ``s ~ U[-1, 1]``, reward ``−(a − 0.8 s)²``; the best policy is ``a = 0.8 s``."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.state = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.state, {}

    def step(self, action):
        reward = -float((np.asarray(action).reshape(1)[0] - 0.8 * self.state[0]) ** 2)
        self.t += 1
        self.state = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.state, reward, False, self.t >= 20, {"cost": 0.0}


class DictPendulum(gym.ObservationWrapper):
    """Pendulum with its observation split into a Dict of two Boxes."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = spaces.Dict(
            {
                "angle": spaces.Box(-1.0, 1.0, (2,), np.float32),
                "speed": spaces.Box(-8.0, 8.0, (1,), np.float32),
            }
        )

    def observation(self, obs):
        return {"angle": obs[:2].astype(np.float32), "speed": obs[2:].astype(np.float32)}


def parameters(model):
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


# ---------------------------------------------------------------- construction and bad input
def test_action_noise_is_refused_with_a_clear_error():
    noise = NormalActionNoise(np.zeros(1), np.ones(1))
    with pytest.raises(ValueError, match="never executes a random action.*action_noise must be None"):
        LSDPG("MlpPolicy", "Pendulum-v1", action_noise=noise)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"neighbours": {"interval_mode": "greedy"}}, ValueError, "neighbours.interval_mode must be"),
        ({"neighbours": {"k": 0}}, ValueError, "neighbours.k"),
        ({"neighbours": {"n_neighbours": 2}}, ValueError, "neighbours has no field 'n_neighbours'; did you mean 'k'"),
        ({"neighbours": 4}, TypeError, "neighbours must be a NeighbourSettings or a dict"),
        ({"virtual_weight": -1.0}, ValueError, "virtual_weight"),
        ({"neighbours": {"radius": 0.0}}, ValueError, "neighbours.radius"),
        ({"max_action_change": -0.1}, ValueError, "max_action_change"),
        ({"lipschitz": {"reward": "big"}}, ValueError, "lipschitz.reward"),
        ({"lipschitz": {"quantile": 0.0}}, ValueError, r"lipschitz.quantile must be in \(0, 1\]"),
        ({"lipschitz": {"cost_q": 1.0}}, TypeError, "lipschitz.cost_q is lipsafe.SafeLSDPG's"),
        ({"exploration": "greedy"}, ValueError, "exploration must be 'actor', 'optimistic'"),
        ({"exploration": {"step": 0.0}}, ValueError, "exploration.step"),
        ({"initial_policy": 3}, TypeError, "initial_policy"),
        ({"initial_policy": {"fit_steps": 2}}, TypeError, "policy"),
        ({"replay_buffer_kwargs": {"n_neighbours": 3}}, ValueError, "contradicts neighbours.k"),
        ({"replay_buffer_class": ReplayBuffer}, TypeError, "cannot look up neighbours"),
        ({"matmul_precision": "low"}, ValueError, "matmul_precision must be one of 'highest', 'high', 'medium'"),
    ],
)
def test_bad_arguments_name_the_problem(kwargs, error, match):
    with pytest.raises(error, match=match):
        LSDPG("MlpPolicy", "Pendulum-v1", **kwargs)


def test_unsupported_spaces_raise():
    with pytest.raises(ValueError, match=r"Discrete\(2\): LSDPG acts in continuous \(Box\) action spaces only"):
        LSDPG("MlpPolicy", "CartPole-v1")  # SB3's bare assert, as one line naming the space and the fix
    # Every observation space SB3 itself accepts is supported (tests/test_spaces.py, tests/test_images.py).


def test_warm_up_executes_the_deterministic_policy():
    """Before learning_starts the executed actions are the actor's own (TD3 would act uniformly)."""
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **{**FAST, "learning_starts": 1000})
    model.learn(50)
    stored = model.replay_buffer.actions[:50, 0]
    obs = th.as_tensor(model.replay_buffer.observations[:50, 0])
    with th.no_grad():
        expected = model.actor(obs).numpy()
    np.testing.assert_allclose(stored, expected, atol=1e-6)


# ---------------------------------------------------------------- equivalence with TD3
def test_all_terms_off_is_noise_free_td3():
    """Bit for bit, with stable-baselines3's critic layout and optimizer loop (the defaults batch the critics
    and fuse Adam: equal up to rounding, ``tests/test_ensemble.py``)."""
    sb3_layout = {"batched_critics": False, "optimizer_kwargs": {"foreach": False}}
    off = {
        "virtual_weight": 0.0,
        "proximal_coef": 0.0,
        "policy_kwargs": {**SMALL, "lipschitz_actor": None, **sb3_layout},
    }
    common = {"batch_size": 32, "learning_starts": 0, "buffer_size": 5_000, "seed": 3}
    lsdpg = LSDPG("MlpPolicy", "Pendulum-v1", **common, **off).learn(150)
    td3 = TD3("MlpPolicy", "Pendulum-v1", action_noise=None, policy_kwargs=SMALL, **common).learn(150)
    assert th.equal(parameters(lsdpg), parameters(td3))
    # ... and with the terms on, the learner really is different.
    on = LSDPG("MlpPolicy", "Pendulum-v1", **common, policy_kwargs={**SMALL, "lipschitz_actor": None, **sb3_layout})
    on.learn(150)
    assert not th.equal(parameters(on), parameters(td3))


# ---------------------------------------------------------------- conformance
def test_seeded_runs_are_identical():
    runs = []
    for _ in range(2):
        model = LSDPG("MlpPolicy", "Pendulum-v1", seed=7, max_action_change=0.2, **FAST).learn(150)
        runs.append((parameters(model), model.replay_buffer.actions[:150].copy()))
    assert th.equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_matmul_precision_is_scoped_to_the_gradient_steps(monkeypatch, tmp_path):
    """``"medium"`` holds inside ``train`` only: acting sees the caller's precision, the spectral norms'
    estimates stay full float32, the flag is restored, and the arithmetic really changes (bfloat16)."""
    seen = []
    forward = LSDPG.critic_loss

    def spy(self, *args, **kwargs):
        seen.append(th.get_float32_matmul_precision())
        return forward(self, *args, **kwargs)

    monkeypatch.setattr(LSDPG, "critic_loss", spy)
    runs = {}
    for precision in ("highest", "medium"):
        seen.clear()
        model = LSDPG("MlpPolicy", "Pendulum-v1", seed=3, matmul_precision=precision, **FAST).learn(60)
        assert set(seen) == {precision} and th.get_float32_matmul_precision() == "highest"
        runs[precision] = parameters(model)
        layer = model.actor.mu[0]
        u, v = layer._u.clone(), layer._v.clone()
        with matmul_precision("medium"):
            layer.power_iteration(1)
            sigma = layer._sigma()
        layer._u.copy_(u), layer._v.copy_(v)
        layer.power_iteration(1)
        assert th.equal(sigma, layer._sigma())  # exact under the caller's "medium" too
    assert not th.equal(runs["highest"], runs["medium"])
    model.save(tmp_path / "model.zip")
    assert LSDPG.load(tmp_path / "model.zip").matmul_precision == "medium"


def test_predict_accepts_every_input_form():
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **FAST)
    obs, _ = model.env.envs[0].reset(seed=0)
    single, _ = model.predict(obs, deterministic=True)
    batch, _ = model.predict(np.stack([obs, obs, obs]), deterministic=True)
    vec, _ = model.predict(model.env.reset(), deterministic=True)
    assert single.shape == (1,) and batch.shape == (3, 1) and vec.shape == (1, 1)
    np.testing.assert_allclose(batch[0], single, rtol=1e-6)  # float32 gemm vs gemv rounding
    assert np.all(np.abs(batch) <= 2.0)


def test_save_load_identical_predictions_and_training_continues(tmp_path):
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **FAST).learn(100)
    obs = np.random.default_rng(0).uniform(-1, 1, (8, 3)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    query = model.replay_buffer.observations[:10, 0]
    near_before = model.replay_buffer.neighbours(query, k=4)

    loaded = LSDPG.load(tmp_path / "model", env=gym.make("Pendulum-v1"))
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert loaded.neighbours == model.neighbours and loaded.lipschitz == model.lipschitz
    assert loaded.policy.actor.lipschitz_actor == model.policy.actor.lipschitz_actor

    loaded.load_replay_buffer(tmp_path / "buffer")
    near_after = loaded.replay_buffer.neighbours(query, k=4)
    assert th.equal(near_before.indices, near_after.indices)
    assert th.allclose(near_before.distances, near_after.distances)
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps == 160
    assert not th.equal(parameters(loaded), parameters(model))


def test_tensorboard_run_is_named_and_logs_the_lipschitz_and_safety_keys(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, tensorboard_log=str(tmp_path), **FAST)
    model.learn(400, log_interval=1)
    assert (tmp_path / "LSDPG_1").is_dir()
    events = EventAccumulator(str(tmp_path / "LSDPG_1"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    expected = {
        "train/actor_loss",
        "train/critic_loss",
        "train/virtual_critic_loss",
        "train/virtual_fraction",
        "lipschitz/actor",
        "lipschitz/critic",
        "lipschitz/actor_empirical",
        "lipschitz/reward_estimate",
        "knn/mean_distance",
        "safety/random_actions",
        "safety/crossed_intervals",
    }
    assert expected <= tags, expected - tags


def test_callbacks_eval_checkpoint_progress_bar_and_evaluate_policy(tmp_path):
    eval_env = gym.make("Pendulum-v1")
    eval_callback = EvalCallback(eval_env, eval_freq=50, n_eval_episodes=1, best_model_save_path=str(tmp_path))
    checkpoint = CheckpointCallback(save_freq=50, save_path=str(tmp_path / "ckpt"))
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **FAST)
    model.learn(100, callback=[eval_callback, checkpoint], progress_bar=True)
    assert (tmp_path / "best_model.zip").exists()
    assert len(list((tmp_path / "ckpt").glob("*.zip"))) == 2
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=1))
    mean, _ = evaluate_policy(model, model.env, n_eval_episodes=1)
    assert math.isfinite(mean)


def test_dict_observations():
    env = DictPendulum(gym.make("Pendulum-v1"))
    model = LSDPG("MultiInputPolicy", env, seed=0, **FAST).learn(120)
    assert isinstance(model.replay_buffer, NeighbourDictReplayBuffer)
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert action.shape == (1,)
    assert math.isfinite(model.logger.name_to_value["train/virtual_critic_loss"])


def test_two_envs_with_vecnormalize_and_train_freq_variants():
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0), norm_reward=True)
    model = LSDPG("MlpPolicy", env, seed=0, train_freq=(1, "episode"), gradient_steps=-1, **FAST)
    with pytest.raises(AssertionError, match="one env"):  # SB3's rule for episodic training, unchanged
        model.learn(60)
    model = LSDPG("MlpPolicy", env, seed=0, train_freq=4, gradient_steps=2, **FAST).learn(120)
    assert model.replay_buffer.n_envs == 2 and model.num_timesteps == 120
    # Distances are in VecNormalize's units: rebuilding them by hand from the stored observations agrees.
    query = model.replay_buffer.observations[:5, 0]
    near = model.replay_buffer.neighbours(query, k=3, env=env)
    scale = 1 / np.sqrt(env.obs_rms.var + env.epsilon)
    stored = model.replay_buffer.observations[: model.replay_buffer.pos].reshape(-1, 3)
    brute = np.sort(np.linalg.norm((stored[None] - query[:, None]) * scale, axis=-1), axis=1)[:, :3]
    np.testing.assert_allclose(near.distances.numpy(), brute, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- the Lipschitz machinery
def test_target_networks_normalise_their_own_drifting_weights():
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **FAST)
    _, target_buffers = model.policy.spectral_norm_buffers()
    initial = [b.clone() for b in target_buffers]
    model.learn(300)
    assert len(target_buffers) == 6  # u and v of the three actor layers (critics: unconstrained)
    # (u of the 1-output last layer is ±1 and cannot move)
    assert not any(th.equal(a, b) for a, b in zip(initial, target_buffers, strict=True) if a.numel() > 1)
    # Both networks stay at the default target constant 20 up to power iteration's small under-estimate.
    assert model.actor.certified_lipschitz() == pytest.approx(20.0, rel=0.05)
    assert model.actor_target.certified_lipschitz() == pytest.approx(20.0, rel=0.05)


def test_spectral_norm_critic_supplies_lipschitz_q():
    model = LSDPG(
        "MlpPolicy",
        "Pendulum-v1",
        seed=0,
        **{**FAST, "policy_kwargs": {**SMALL, "critic_spectral_norm": True, "lipschitz_critic": 20.0}},
    ).learn(100)
    online, _ = model.policy.spectral_norm_buffers()
    assert len(online) == 6 + 2 * 6
    used = model.logger.name_to_value["lipschitz/critic"]
    assert used == pytest.approx(model.critic.certified_lipschitz(), rel=0.05)
    assert 15.0 < used < 25.0


def _fixed_samples(model, n_queries=2, k=3, seed=0):
    """A hand-made NeighbourReplayBufferSamples with Pendulum-shaped tensors."""
    g = th.Generator().manual_seed(seed)

    def r(*shape):
        return th.rand(*shape, generator=g) * 2 - 1

    batch = n_queries
    return NeighbourReplayBufferSamples(
        observations=r(batch, 3),
        actions=r(batch, 1),
        next_observations=r(batch, 3),
        dones=th.zeros(batch, 1),
        rewards=r(batch, 1),
        indices=th.arange(batch),
        neighbour_indices=th.arange(n_queries * k).reshape(n_queries, k),
        neighbour_distances=th.rand(n_queries, k, generator=g),
        neighbour_mask=th.tensor([[True, True, False], [True, True, True]]),
        neighbour_observations=r(n_queries, k, 3),
        neighbour_actions=r(n_queries, k, 1),
        neighbour_rewards=r(n_queries, k),
        neighbour_next_observations=r(n_queries, k, 3),
        neighbour_dones=th.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
    )


@pytest.mark.parametrize("mode", ["pessimistic", "optimistic"])
def test_virtual_targets_equal_the_design_formula(mode):
    model = LSDPG(
        "MlpPolicy",
        "Pendulum-v1",
        seed=0,
        neighbours={"interval_mode": mode, "k": 3},
        lipschitz={"reward": 2.0, "delta": 0.5, "q": 3.0},
        gamma=0.9,
        **FAST,
    )
    data = _fixed_samples(model)
    batch = Batch(data, 2, model.neighbours.radius, virtual=True)
    virtual = batch.virtual
    next_values = th.linspace(-1.0, 1.0, 6)[:, None]
    constants = model._constants()
    lower, upper = intervals.virtual_interval(
        virtual, next_values, model.gamma, constants.reward, constants.value, constants.delta
    )
    targets = lower if mode == "pessimistic" else upper
    sign = -1.0 if mode == "pessimistic" else 1.0
    lipschitz_v = 3.0 * (1 + model.actor.certified_lipschitz())
    assert constants.value == pytest.approx(lipschitz_v)
    for i in range(2):
        for j in range(3):
            row = i * 3 + j
            used = bool(data.neighbour_mask[i, j])
            delta = float(data.neighbour_distances[i, j]) if used else 0.0
            s_hat = data.observations[i] + data.neighbour_next_observations[i, j] - data.neighbour_observations[i, j]
            th.testing.assert_close(virtual.next_observations[row], s_hat)
            th.testing.assert_close(virtual.observations[row], data.observations[i])
            th.testing.assert_close(virtual.actions[row], data.neighbour_actions[i, j])
            assert float(virtual.use[row]) == float(used)
            expected = (
                float(data.neighbour_rewards[i, j])
                + sign * 2.0 * delta
                + 0.9
                * (1 - float(data.neighbour_dones[i, j]))
                * (float(next_values[row]) + sign * lipschitz_v * 0.5 * delta)
            )
            assert float(targets[row]) == pytest.approx(expected, rel=1e-5, abs=1e-5)
    far = Batch(data, 2, 0.5, virtual=True).virtual.use.reshape(2, 3).bool()  # farther neighbours are not used
    assert th.equal(far, data.neighbour_mask & (data.neighbour_distances <= 0.5))


def test_virtual_loss_interval_penalises_only_leaving_the_interval():
    q = th.tensor([[0.0], [2.0], [5.0]])
    lower, upper = th.full((3, 1), 1.0), th.full((3, 1), 3.0)

    def errors(loss, mode):
        return intervals.virtual_errors(q, lower, upper, loss, mode)

    th.testing.assert_close(errors("interval", "pessimistic"), th.tensor([[1.0], [0.0], [4.0]]))
    # regression on the interval_mode end
    th.testing.assert_close(errors("target", "pessimistic"), th.tensor([[1.0], [1.0], [16.0]]))
    th.testing.assert_close(errors("target", "optimistic"), th.tensor([[9.0], [1.0], [4.0]]))
    with pytest.raises(ValueError, match="virtual_loss"):
        LSDPG("MlpPolicy", "Pendulum-v1", neighbours={"virtual_loss": "huber"})


def test_best_neighbour_action_follows_the_interval_ordering():
    """μ's point value 1.0; neighbour A: Q = 1.5, δ = 0.1 → [1.2, 1.8]; neighbour B: Q = 2.0, δ = 1 → [−1, 5]."""
    values = th.tensor([[1.5, 2.0]])
    distances, mask = th.tensor([[0.1, 1.0]]), th.tensor([[True, True]])
    actions = th.tensor([[[0.3], [-0.7]]])
    own_action, own_q = th.tensor([[0.9]]), th.tensor([[1.0]])

    def best(mode, radius=math.inf):
        use = mask & (distances <= radius)
        return float(intervals.best_neighbour_actions(own_action, own_q, actions, values, distances, use, 3.0, mode))

    assert best("pessimistic") == pytest.approx(0.3)
    assert best("optimistic") == pytest.approx(-0.7)
    assert best("optimistic", radius=0.05) == pytest.approx(0.9)  # both neighbours too far: keep μ(s)


def test_max_action_change_bounds_every_actor_step():
    kwargs = {**FAST, "learning_rate": 0.05, "policy_kwargs": {**SMALL, "lipschitz_actor": None}}
    free = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, **kwargs).learn(150)
    steps = []

    class Record(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):
            value = self.model.logger.name_to_value.get("safety/max_action_change")
            if value is not None:
                steps.append(value)

    capped = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, max_action_change=0.01, **kwargs)
    capped.learn(150, callback=Record())
    assert steps and max(steps) <= 0.01
    # Without the cap the same learner moves its actions much more in one step: the cap did something.
    obs = th.as_tensor(free.replay_buffer.observations[:100, 0])
    assert "safety/max_action_change" not in free.logger.name_to_value
    with th.no_grad():
        assert not th.allclose(free.actor(obs), capped.actor(obs), atol=0.01)


def test_safety_monitor_keeps_executed_actions_near_the_data():
    model = LSDPG("MlpPolicy", TrackingEnv(), seed=0, safety_radius=0.3, neighbours={"k": 2}, **FAST)
    model.set_logger(configure(None, []))
    buffer = model.replay_buffer
    for s, a in ((0.0, 0.5), (0.1, -0.5), (0.9, 0.0)):
        obs = np.array([[s]], np.float32)
        buffer.add(obs, obs, np.array([[a]], np.float32), np.zeros(1), np.zeros(1), [{}])
    model._last_obs = np.array([[0.05], [0.9], [0.05]], np.float32)
    actions = np.array([[0.6], [0.9], [-1.0]], np.float32)
    kept = model._keep_near_data(actions)
    # row 0: d_SA to (0, 0.5) is 0.05 + 0.1 = 0.15 <= 0.3: unchanged.
    # row 1: nearest (0.9, 0.0) at d_SA 0.9: moved to ‖a − 0‖ = 0.3 − 0 → a = 0.3.
    # row 2: nearest (0.1, -0.5) at d_SA 0.05 + 0.5: moved to ‖a + 0.5‖ = 0.25 → a = -0.75.
    np.testing.assert_allclose(kept[:, 0], [0.6, 0.3, -0.75], atol=1e-6)
    assert model.logger.name_to_value["safety/projected_fraction"] == pytest.approx(2 / 3)


# ---------------------------------------------------------------- initial policy and learning
def test_initial_policy_is_executed_then_fitted(tmp_path):
    def controller(obs):
        return 0.8 * np.asarray(obs).reshape(-1, 1)

    model = LSDPG(
        "MlpPolicy",
        TrackingEnv(),
        seed=0,
        initial_policy={"policy": controller, "fit_steps": 300},
        **{**FAST, "learning_starts": 200},
    )
    model.learn(201)
    buffer = model.replay_buffer
    np.testing.assert_allclose(buffer.actions[:200, 0], 0.8 * buffer.observations[:200, 0], atol=1e-6)
    obs = th.linspace(-1, 1, 50)[:, None]
    with th.no_grad():
        assert float((model.actor(obs) - 0.8 * obs).abs().max()) < 0.1
    assert model.initial_policy is not None
    model.save(tmp_path / "initial_policy")  # a lambda or closure must not break saving
    assert LSDPG.load(tmp_path / "initial_policy").initial_policy is None


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_neighbours": 2}, r"LSDPG takes no n_neighbours: .* neighbours=\{'k': ...\} \(lipsafe.NeighbourSettings"),
        ({"lipschitz_delta": 0.1}, r"lipschitz=\{'delta': ...\} \(lipsafe.LipschitzSettings\(delta=...\)\)"),
        ({"optimism": 2.0}, r"exploration=\{'optimism': ...\} \(lipsafe.OptimisticExploration"),
        ({"initial_policy_fit_steps": 9}, r"initial_policy=\{'fit_steps': ...\}"),
        ({"anchor_coef": 1.0}, "LSDPG takes no anchor_coef: removed, measured no better"),
        ({"novelty_refresh": True}, "LSDPG takes no novelty_refresh: removed, measured no better"),
        ({"optimistic_critic": False}, "LSDPG takes no optimistic_critic: removed, measured no better"),
        ({"shield_coef": 1.0}, r"LSDPG takes no shield_coef: it has no cost budget.* shield=\{'coef': ...\}"),
        ({"cost_limit": 1.0}, "LSDPG takes no cost_limit: it has no cost budget"),
    ],
)
def test_flat_and_removed_keywords_name_what_to_write(kwargs, match):
    with pytest.raises(TypeError, match=match):
        LSDPG("MlpPolicy", "Pendulum-v1", **kwargs)


def test_settings_objects_and_their_dicts_build_the_same_learner():
    from lipsafe import InitialPolicy, LipschitzSettings, NeighbourSettings, OptimisticExploration

    def hold(obs):
        return np.zeros((len(np.asarray(obs).reshape(-1, 3)), 1))

    as_objects = LSDPG(
        "MlpPolicy", "Pendulum-v1", neighbours=NeighbourSettings(k=2, interval_mode="optimistic"),
        lipschitz=LipschitzSettings(delta=0.5), exploration=OptimisticExploration(optimism=0.5),
        initial_policy=InitialPolicy(hold, fit_steps=7, bounds="raise"),
    )  # fmt: skip
    as_dicts = LSDPG(
        "MlpPolicy", "Pendulum-v1", neighbours={"k": 2, "interval_mode": "optimistic"}, lipschitz={"delta": 0.5},
        exploration={"optimism": 0.5}, initial_policy={"policy": hold, "fit_steps": 7, "bounds": "raise"},
    )  # fmt: skip
    for model in (as_objects, as_dicts):
        assert model.neighbours == NeighbourSettings(k=2, interval_mode="optimistic")
        assert model.lipschitz == LipschitzSettings(delta=0.5) and model.constants.given["delta"] == 0.5
        assert model.exploration == OptimisticExploration(optimism=0.5)
        assert (model.initial_policy, model.initial_policy_fit_steps, model.initial_policy_bounds) == (hold, 7, "raise")
        assert model.replay_buffer.n_neighbours == 2
    plain = LSDPG("MlpPolicy", "Pendulum-v1", exploration="optimistic", initial_policy=hold)
    assert plain.exploration == OptimisticExploration() and plain.initial_policy_fit_steps == 1000
    assert LSDPG("MlpPolicy", "Pendulum-v1", exploration="actor").exploration is None


def test_learns_the_tracking_task_without_noise():
    env = TrackingEnv()
    # L = 5: at the default 20 the fixed per-layer norm 20^(1/2) makes this 1-16-1 actor start too steep
    # to learn the task in this budget.
    policy_kwargs = {"net_arch": [16], "lipschitz_actor": 5.0}
    model = LSDPG("MlpPolicy", env, seed=0, learning_rate=3e-3, gamma=0.5, **{**FAST, "policy_kwargs": policy_kwargs})
    before, _ = evaluate_policy(model, env, n_eval_episodes=10)
    model.learn(1500)
    after, _ = evaluate_policy(model, env, n_eval_episodes=10)
    assert after > 0.5 * before  # returns are negative: the squared error fell by more than half
    assert after > -0.5  # 20 steps: mean squared error below 0.025 per step


def test_dummy_vec_env_and_policy_certified_bound_reach_safety_metrics(no_random_actions):
    env = DummyVecEnv([TrackingEnv, TrackingEnv])
    model = no_random_actions(LSDPG("MlpPolicy", env, seed=0, **FAST))
    safety = SafetyMetricsCallback(csv_path=None)
    model.learn(100, callback=safety)
    assert model.policy.certified_lipschitz() == pytest.approx(model.actor.certified_lipschitz())
    assert no_random_actions.calls == 50  # every step's actions chose without a random draw (2 envs a call)


# ---------------------------------------------------------------- the two semantic slips (issue 17)
def test_interval_comparison_uses_one_critic_for_both_sides(monkeypatch):
    """The neighbours' Q₁(s_j, a_j) in the proximal comparison come from the critic after its step, as
    the policy's own Q₁(s_i, μ(s_i)) does (the critic is not changed again before the actor step)."""
    model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, policy_delay=1, neighbours={"update_freq": 1}, **FAST).learn(80)
    seen = {}
    original = intervals.best_neighbour_actions

    def spy(own_actions, own_q, neighbour_actions, neighbour_q, *args):
        seen.update(own_q=own_q.clone(), neighbour_q=neighbour_q.clone(), actions=own_actions.clone())
        return original(own_actions, own_q, neighbour_actions, neighbour_q, *args)

    sampled = []
    sample = model._sample_batch
    monkeypatch.setattr(intervals, "best_neighbour_actions", spy)
    monkeypatch.setattr(model, "_sample_batch", lambda size: sampled.append(sample(size)) or sampled[-1])
    model.train(gradient_steps=1, batch_size=32)
    queried, n = sampled[0].queried, seen["neighbour_q"].shape[0]
    with th.no_grad():  # the critic now is the critic of the actor step (only its target moved since)
        after = model.critic.q1_forward(
            queried.neighbours.observations.reshape(-1, 3), queried.neighbours.actions.reshape(-1, 1)
        ).reshape(n, -1)
        own = model.critic.q1_forward(queried.observations, seen["actions"])
    th.testing.assert_close(seen["neighbour_q"], after)
    th.testing.assert_close(seen["own_q"], own)


def test_max_action_change_that_never_binds_leaves_training_identical():
    """The backtracking's forwards run as the actor acts: they take no power-iteration step, so a cap
    that never binds changes nothing, normalisation vectors included."""
    runs = []
    for cap in (None, 1e9):
        model = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, max_action_change=cap, **FAST).learn(120)
        runs.append(th.cat([b.flatten() for b in model.actor.state_dict().values()]))
    assert th.equal(runs[0], runs[1])


def test_one_update_assembles_critic_and_actor_losses_as_the_formulas_say():
    """One gradient step by hand (docs/design.md §5): the critic loss
    ``Σ_k MSE(Q_k, y) + w · Σ_k mean_used(relu(lower − Q_k)² + relu(Q_k − upper)²)`` and the actor loss
    ``−Q₁(s, μ(s)) + c · ‖μ(s_i) − a*_i‖²`` stepped with copies of the optimisers give the very
    parameters ``train()`` produced, so dropping a term, a weight or a sign fails this test."""
    import copy

    from lipsafe.lipschitz import interval_argmax

    # A large L_Q lets neighbour actions win the optimistic comparison; a small L_Δs keeps the virtual
    # intervals narrow enough for the critic to leave them.
    L_R, L_D, L_Q, radius, weight, coef, gamma = 0.05, 1e-4, 50.0, 0.15, 0.5, 0.7, 0.9
    model = LSDPG(
        "MlpPolicy", "Pendulum-v1", seed=0, policy_delay=1, virtual_weight=weight, proximal_coef=coef, gamma=gamma,
        neighbours={"update_freq": 1, "k": 4, "virtual_batch_size": 32, "radius": radius,
                    "interval_mode": "optimistic"},
        lipschitz={"reward": L_R, "delta": L_D, "q": L_Q}, **FAST,
    ).learn(100)  # fmt: skip
    # A fixed small buffer whose actions differ from the policy's, so that neighbour actions compete.
    buffer = model.replay_buffer
    buffer.actions[: buffer.pos] = np.random.default_rng(0).uniform(-1, 1, buffer.actions[: buffer.pos].shape)
    critic, actor = copy.deepcopy(model.critic), copy.deepcopy(model.actor)  # with their optimisers
    critic_target, actor_target = copy.deepcopy(model.critic_target), copy.deepcopy(model.actor_target)
    critic.set_training_mode(True)
    actor.set_training_mode(True)
    lipschitz_pi = model._certified_bound("actor")
    n, k, batch = 8, 4, 32  # ceil(virtual_batch_size / n_neighbours) queried transitions
    np.random.seed(5)
    th.manual_seed(5)
    model.train(gradient_steps=1, batch_size=batch)
    logged = dict(model.logger.name_to_value)

    np.random.seed(5)
    th.manual_seed(5)
    data = model.replay_buffer.sample(batch, n_neighbour_queries=n)
    use = data.neighbour_mask & (data.neighbour_distances <= radius)
    assert 0 < use.float().mean() < 1  # some neighbours beyond the radius: the `use` weights matter
    delta = th.where(use, data.neighbour_distances, th.zeros_like(data.neighbour_distances)).reshape(-1, 1)
    s_i = data.observations[:n].unsqueeze(1).expand(-1, k, -1)
    virtual_obs = s_i.reshape(-1, 3)
    virtual_next = (s_i + data.neighbour_next_observations - data.neighbour_observations).reshape(-1, 3)
    obs = th.cat([data.observations, virtual_obs])
    acts = th.cat([data.actions, data.neighbour_actions.reshape(-1, 1)])
    nxt = th.cat([data.next_observations, virtual_next])
    with th.no_grad():
        noise = acts.clone().normal_(0, model.target_policy_noise).clamp(-0.5, 0.5)
        next_v = th.min(*critic_target(nxt, (actor_target(nxt) + noise).clamp(-1, 1)))
        y = data.rewards + (1 - data.dones) * gamma * next_v[:batch]
        continuing = gamma * (1 - data.neighbour_dones.reshape(-1, 1))
        centre = data.neighbour_rewards.reshape(-1, 1) + continuing * next_v[batch:]
        half = (L_R + continuing * L_Q * (1 + lipschitz_pi) * L_D) * delta
        lower, upper = centre - half, centre + half
    used = use.reshape(-1, 1).float()
    q1, q2 = critic(obs, acts)
    real = F.mse_loss(q1[:batch], y) + F.mse_loss(q2[:batch], y)
    virtual = sum(
        ((F.relu(lower - q[batch:]) ** 2 + F.relu(q[batch:] - upper) ** 2) * used).sum() / used.sum() for q in (q1, q2)
    )
    assert virtual.item() > 0  # narrow intervals: the critic leaves some, the interval term is active
    critic.optimizer.zero_grad()
    (real + weight * virtual).backward()
    critic.optimizer.step()
    assert logged["train/critic_loss"] == pytest.approx(real.item(), rel=1e-5)
    assert logged["train/virtual_critic_loss"] == pytest.approx(virtual.item(), rel=1e-5)
    th.testing.assert_close(
        th.cat([p.detach().flatten() for p in critic.parameters()]),
        th.cat([p.detach().flatten() for p in model.critic.parameters()]),
    )

    # The actor step sees the critic after its step, for its own value and for the neighbours'.
    mu = actor(data.observations)
    q_pi = model.critic.q1_forward(data.observations, mu)
    with th.no_grad():
        neighbour_q = model.critic.q1_forward(
            data.neighbour_observations.reshape(-1, 3), data.neighbour_actions.reshape(-1, 1)
        ).reshape(n, k)
    width = L_Q * delta.reshape(n, k)
    never = th.full_like(neighbour_q, -math.inf)
    own = q_pi[:n].detach()
    best = interval_argmax(
        th.cat([own, th.where(use, neighbour_q - width, never)], dim=1),
        th.cat([own, th.where(use, neighbour_q + width, never)], dim=1),
        order="optimistic",
    )
    assert (best > 0).any()  # a neighbour action beats μ(s_i): the proximal term pulls
    candidates = th.cat([mu[:n].detach().unsqueeze(1), data.neighbour_actions], dim=1)
    proximal = ((mu[:n] - candidates[th.arange(n), best]) ** 2).sum(dim=1).mean()
    actor_loss = -q_pi.mean() + coef * proximal
    actor.optimizer.zero_grad()
    actor_loss.backward()
    # Adam divides by the gradient's running scale, so compare the gradients themselves too.
    th.testing.assert_close([p.grad for p in actor.parameters()], [p.grad for p in model.actor.parameters()])
    actor.optimizer.step()
    assert coef * proximal.item() > 1e-3 * abs(q_pi.mean().item())
    assert logged["train/proximal_loss"] == pytest.approx(proximal.item(), rel=1e-5)
    assert logged["train/actor_loss"] == pytest.approx(actor_loss.item(), rel=1e-5)
    th.testing.assert_close(
        th.cat([p.detach().flatten() for p in actor.parameters()]),
        th.cat([p.detach().flatten() for p in model.actor.parameters()]),
    )


def test_lipschitz_constants_given_certified_estimated_and_pickled():
    import pickle

    from lipsafe.lsdpg.constants import CERTIFY_EVERY, LipschitzConstants

    constants = LipschitzConstants(reward=2.0, delta="auto", q="auto", quantile=0.5, ema=0.5)
    assert constants.value("reward") == 2.0 and constants.value("delta") == 0.0  # no estimate yet
    constants.update("delta", th.tensor([1.0, 2.0, 3.0]))  # median 2
    constants.update("delta", th.tensor([4.0]))  # EMA: 0.5 · 2 + 0.5 · 4
    assert constants.value("delta") == pytest.approx(3.0)
    assert constants.value("q", certified=lambda: 7.0) == 7.0  # a certificate beats an estimate
    calls = []
    bound = lambda: calls.append(1) or 5.0  # noqa: E731
    assert constants.certified("critic", bound, 10) == constants.certified("critic", bound, 10 + CERTIFY_EVERY - 1)
    assert len(calls) == 1  # cached
    constants.certified("critic", bound, 10 + CERTIFY_EVERY)
    assert len(calls) == 2
    # The cache travels with the saved weights: kept through the load of those weights (SB3's own
    # set_parameters), forgotten by any later set_parameters (other weights).
    loaded = pickle.loads(pickle.dumps(constants))
    assert loaded.estimates == constants.estimates and loaded._certified == constants._certified
    loaded.forget_certificates(loading=True)
    assert loaded._certified == constants._certified
    loaded.forget_certificates(loading=True)
    assert loaded._certified == {}
    with pytest.raises(ValueError, match="lipschitz.q must be a finite number >= 0 or 'auto'"):
        LipschitzConstants(q=-1.0)


@pytest.mark.parametrize("lipschitz_actor", [None, 20.0])
def test_the_saturation_penalty_by_hand(lipschitz_actor):
    """``−mean Q₁(s, μ(s)) + saturation_coef · mean ‖u‖²``, ``u`` the input of the actor's final tanh."""
    from lipsafe.lsdpg.batch import Batch

    model = LSDPG(
        "MlpPolicy", "Pendulum-v1", saturation_coef=0.3, virtual_weight=0.0, proximal_coef=0.0, learning_starts=50,
        batch_size=16, policy_kwargs={"net_arch": [8, 8], "lipschitz_actor": lipschitz_actor}, seed=0,
    ).learn(60)  # fmt: skip
    batch = Batch(model.replay_buffer.sample(16, n_neighbour_queries=0), 0, math.inf, virtual=False)
    loss, info = model.actor_loss(batch, model._constants())
    obs = batch.samples.observations
    with th.no_grad():
        mu = model.actor(obs)
        pre = th.atanh(((mu - model.actor.mu[-1].offset) / model.actor.mu[-1].scale) if lipschitz_actor else mu)
        objective = -model.critic.q1_forward(obs, mu).mean()
    saturation = (pre**2).sum(dim=1).mean()
    assert saturation.item() > 1e-3 and info["train/saturation_loss"] == pytest.approx(saturation.item(), rel=1e-4)
    assert loss.item() == pytest.approx(objective.item() + 0.3 * saturation.item(), rel=1e-4)
    model.actor.zero_grad()
    loss.backward()  # the penalty reaches the actor's weights
    assert all(p.grad is not None for p in model.actor.parameters())


def test_the_saturation_penalty_needs_a_tanh_actor():
    from lipsafe.lsdpg.batch import Batch

    model = LSDPG("MlpPolicy", "Pendulum-v1", saturation_coef=0.1, learning_starts=20, batch_size=8, seed=0).learn(20)
    model.actor.mu[-1] = th.nn.Identity()  # an actor whose output is not squashed
    batch = Batch(model.replay_buffer.sample(8, n_neighbour_queries=0), 0, math.inf, virtual=False)
    with pytest.raises(ValueError, match="saturation_coef > 0 penalises the input of the actor's final tanh"):
        model.actor_loss(batch, model._constants())


def test_the_constructors_keep_their_surface_small():
    """LSDPG's keywords are TD3's plus its core and one settings object a feature (at most 35, TD3's 25 among
    them); SafeLSDPG adds at most 6 of its own; every settings object is also accepted as a dict."""
    import inspect

    from lipsafe import SafeLSDPG

    own = [k for k in inspect.signature(LSDPG.__init__).parameters if k not in ("self", "unknown")]
    sb3 = [k for k in inspect.signature(TD3.__init__).parameters if k not in ("self", "n_steps")]
    assert len(own) <= 35 and set(sb3) <= set(own)
    added = set(inspect.signature(SafeLSDPG.__init__).parameters) - {
        "self", "policy", "env", "kwargs", "_init_setup_model"
    }  # fmt: skip
    assert added == {"cost_limit", "shield", "multiplier", "cost_gamma", "certificate"}
