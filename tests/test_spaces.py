"""Every observation space TD3 accepts, LSDPG accepts (in the style of SB3's test_spaces.py,
test_dict_env.py and test_save_load.py): discrete, multi-discrete, binary and mixed Dict observations
(images: tests/test_images.py)."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from lipsafe import LSDPG, NeighbourDictReplayBuffer, NeighbourHerReplayBuffer, NeighbourReplayBuffer
from lipsafe.common.observations import DISCRETE_MATCH
from lipsafe.lsdpg.batch import Batch

BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)
SPACES = {
    "discrete": spaces.Discrete(4),
    "multi_discrete": spaces.MultiDiscrete([3, 2]),
    "multi_binary": spaces.MultiBinary(3),
    "mixed_dict": spaces.Dict({"cell": spaces.Discrete(3), "bits": spaces.MultiBinary(2), "vec": BOX}),
}


class ObservationEnv(gym.Env):
    """Random observations of ``space``; reward ``-(a − target(obs))²`` so that the action must depend on them."""

    def __init__(self, space: spaces.Space):
        self.observation_space = space
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._obs = None

    def _target(self) -> float:
        flat = spaces.flatten(self.observation_space, self._obs)
        return float(np.tanh(flat.sum() - 1.0))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(1 << 30)))
        self._obs = self.observation_space.sample()
        return self._obs, {}

    def step(self, action):
        reward = -float((np.asarray(action).item() - self._target()) ** 2)
        self._obs = self.observation_space.sample()
        return self._obs, reward, False, self.np_random.random() < 0.1, {}


def model_for(space, **kwargs):
    policy = "MultiInputPolicy" if isinstance(space, spaces.Dict) else "MlpPolicy"
    return LSDPG(
        policy, ObservationEnv(space), learning_starts=50, batch_size=32, neighbours={"virtual_batch_size": 64, "k": 4},
        policy_kwargs={"net_arch": [16]}, seed=0, **kwargs,
    )  # fmt: skip


@pytest.mark.parametrize("name", sorted(SPACES))
def test_trains_saves_loads_and_predicts_on_every_space(name, tmp_path, no_random_actions):
    space = SPACES[name]
    model = no_random_actions(model_for(space))
    model.learn(150)
    assert model._n_updates > 0 and no_random_actions.calls == 150
    obs = space.sample()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,)
    batch = {k: np.stack([v] * 5) for k, v in obs.items()} if isinstance(obs, dict) else np.stack([obs] * 5)
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (5, 1)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = LSDPG.load(tmp_path / "model", env=ObservationEnv(space))
    loaded.load_replay_buffer(tmp_path / "buffer")
    np.testing.assert_allclose(loaded.predict(batch, deterministic=True)[0], actions, atol=1e-6)
    loaded.learn(60, reset_num_timesteps=False)
    if name == "mixed_dict":  # determinism (once: each space shares the code path): same seed, same parameters
        again = model_for(space)
        again.learn(150)
        for a, b in zip(model.actor.parameters(), again.actor.parameters(), strict=True):
            assert th.equal(a, b)


def fill(buffer, space, n, rng):
    space.seed(0)
    for _ in range(n):
        obs, next_obs = space.sample(), space.sample()
        if isinstance(space, spaces.Dict):
            obs = {k: np.asarray(v)[None] for k, v in obs.items()}
            next_obs = {k: np.asarray(v)[None] for k, v in next_obs.items()}
        else:
            obs, next_obs = np.asarray(obs)[None], np.asarray(next_obs)[None]
        buffer.add(obs, next_obs, rng.uniform(-1, 1, (1, 1)), rng.normal(size=1), np.zeros(1), [{}])


def test_neighbours_share_the_discrete_parts_and_measure_the_box_part(rng):
    space = SPACES["mixed_dict"]
    buffer = NeighbourDictReplayBuffer(30, space, spaces.Box(-1, 1, (1,)), n_neighbours=5)
    fill(buffer, space, 30, rng)  # 12 discrete combinations: some have fewer than 5 other rows
    np.random.seed(0)
    data = buffer.sample(64)
    use = data.neighbour_mask
    assert bool(use.any()) and not bool(use.all())  # mismatching neighbours are masked
    for key in ("cell", "bits"):
        query = data.observations[key].unsqueeze(1).expand_as(data.neighbour_observations[key])
        same = (query == data.neighbour_observations[key]).reshape(*use.shape, -1).all(-1)
        assert bool(same[use].all())  # every usable neighbour matches on the discrete entries
    box_gap = th.linalg.vector_norm(data.observations["vec"].unsqueeze(1) - data.neighbour_observations["vec"], dim=-1)
    np.testing.assert_allclose(data.neighbour_distances[use].numpy(), box_gap[use].numpy(), rtol=1e-5, atol=1e-6)
    assert float(data.neighbour_distances[use].max()) < DISCRETE_MATCH / 2
    # ŝ' = s_i + Δs: on a discrete entry it is the neighbour's own successor (a valid index).
    virtual = Batch(data, 64, 10.0, virtual=True).virtual
    np.testing.assert_array_equal(
        virtual.next_observations["cell"].numpy(), data.neighbour_next_observations["cell"].reshape(-1, 1).numpy()
    )
    expected_vec = data.observations["vec"].unsqueeze(1) + (
        data.neighbour_next_observations["vec"] - data.neighbour_observations["vec"]
    )
    np.testing.assert_allclose(virtual.next_observations["vec"].numpy(), expected_vec.reshape(-1, 2).numpy())


def test_a_discrete_space_in_the_box_buffer_and_its_query_api(rng):
    space = spaces.Discrete(5)
    buffer = NeighbourReplayBuffer(100, space, spaces.Box(-1, 1, (1,)), n_neighbours=3)
    fill(buffer, space, 100, rng)
    near = buffer.neighbours(np.array([[2], [4]]), k=3)
    assert bool(near.mask.all())  # 100 draws of 5 cells: at least 3 of each
    assert (near.observations.reshape(2, 3).numpy() == np.array([[2], [4]])).all()
    assert float(near.distances.max()) == 0.0


@pytest.mark.parametrize("discrete_obs_space", [False, True])
def test_her_on_sb3s_bit_flipping_goal_env(discrete_obs_space):
    env = BitFlippingEnv(n_bits=4, continuous=True, max_steps=4, discrete_obs_space=discrete_obs_space)
    model = LSDPG(
        "MultiInputPolicy", env, replay_buffer_class=NeighbourHerReplayBuffer, learning_starts=20, batch_size=16,
        neighbours={"virtual_batch_size": 32, "k": 4}, policy_kwargs={"net_arch": [16]}, seed=0,
    )  # fmt: skip
    model.learn(80)
    assert model._n_updates > 0


class BatchNormExtractor(BaseFeaturesExtractor):
    def __init__(self, observation_space):
        super().__init__(observation_space, features_dim=4)
        self.net = th.nn.Sequential(th.nn.Linear(2, 4), th.nn.BatchNorm1d(4), th.nn.Dropout(0.1))

    def forward(self, observations):
        return self.net(observations)


def test_an_uncertifiable_extractor_warns_and_falls_back_on_the_empirical_estimate():
    env = ObservationEnv(BOX)
    kwargs = {"net_arch": [8], "features_extractor_class": BatchNormExtractor}
    with pytest.warns(UserWarning, match="cannot certify the features extractor BatchNormExtractor"):
        model = LSDPG("MlpPolicy", env, learning_starts=50, batch_size=32, neighbours={"k": 4}, policy_kwargs=kwargs)
    model.learn(150)
    assert model.policy.certified_lipschitz() is None
    assert "lipschitz/actor" not in model.logger.name_to_value
    assert model._policy_lipschitz() == (model._actor_empirical or 0.0)
    with warnings.catch_warnings():  # the explicit opt-out says nothing
        warnings.simplefilter("error")
        LSDPG("MlpPolicy", env, policy_kwargs={**kwargs, "lipschitz_actor": None})




class DummyDictEnv(gym.Env):
    """stable-baselines3's ``test_dict_env.py`` DummyDictEnv, continuous actions: an image and a vector."""

    def __init__(self):
        self.observation_space = spaces.Dict(
            {"img": spaces.Box(0, 255, (1, 36, 36), np.uint8), "vec": spaces.Box(-1, 1, (2,), np.float32)}
        )
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_sb3s_dict_vec_normalize_case_with_norm_obs_keys():
    """stable-baselines3's ``test_dict_env.py::test_vec_normalize`` with LSDPG in place of TD3: VecNormalize
    normalising only the vector entry beside an image (the neighbour buffer refused it before)."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env = VecNormalize(DummyVecEnv([lambda: gym.wrappers.TimeLimit(DummyDictEnv(), 100)]), norm_obs_keys=["vec"])
    kwargs = dict(buffer_size=250, policy_kwargs=dict(net_arch=[32]), train_freq=8, gradient_steps=1)
    model = LSDPG("MultiInputPolicy", env, gamma=0.5, seed=1, **kwargs)
    model.learn(total_timesteps=256)
    evaluate_policy(model, env, n_eval_episodes=5, warn=False)
    assert model._n_updates > 0


@pytest.mark.parametrize("cls", ["LSDPG", "TD3Lag", "SafeLSDPG"])
def test_a_discrete_action_task_is_refused_in_one_line_naming_the_space(cls):
    import lipsafe

    with pytest.raises(ValueError, match=r"CartPole-v1 has the action space Discrete\(2\).* continuous"):
        getattr(lipsafe, cls)("MlpPolicy", "CartPole-v1")
