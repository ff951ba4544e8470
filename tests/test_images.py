"""Image observations for LSDPG (issue 24): CnnPolicy, image entries in MultiInputPolicy, exact
neighbours on whole frames through down-sampled keys, frames in SB3's normalised units."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import lipsafe  # noqa: F401 - registers PixelPoint-v0
from lipsafe import LSDPG, NeighbourDictReplayBuffer, NeighbourReplayBuffer, SafeLSDPG
from lipsafe.common.observations import image_key, image_pool, key_size
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.policies import features_extractor_lipschitz
from lipsafe.nn import certified_lipschitz

FRAME = spaces.Box(0, 255, (36, 36, 1), np.uint8)
ACTION = spaces.Box(-1.0, 1.0, (2,), np.float32)


def pixel_frames(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` frames of PixelPoint-v0 at random positions and the frames one random step later."""
    env = gym.make("PixelPoint-v0").unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    frames, nexts = [], []
    for _ in range(n):
        env.state = rng.uniform(-1, 1, 2)
        frames.append(env._obs())
        nexts.append(env.step(rng.uniform(-1, 1, 2))[0])
    return np.stack(frames), np.stack(nexts)


def filled_buffer(n: int = 300, k: int = 6) -> tuple[NeighbourReplayBuffer, np.ndarray]:
    frames, nexts = pixel_frames(n)
    buffer = NeighbourReplayBuffer(n, FRAME, ACTION, n_neighbours=k)
    rng = np.random.default_rng(1)
    for frame, nxt in zip(frames, nexts, strict=True):
        buffer.add(frame[None], nxt[None], rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), np.zeros(1), [{}])
    return buffer, frames


def test_frames_are_in_normalised_units_alike_in_float32_and_float64():
    pixels = np.arange(256, dtype=np.uint8).reshape(256, 1, 1, 1)
    space = spaces.Box(0, 255, (1, 1, 1), np.uint8)
    from lipsafe.common.observations import features

    single, double = features(space, pixels, np.float32), features(space, pixels)
    np.testing.assert_array_equal(single, double.astype(np.float32))  # the same rounding of every k / 255
    np.testing.assert_array_equal(double[:, 0], np.arange(256) / 255.0)


def test_the_down_sampled_key_is_a_lower_bound_of_the_frame_distance():
    assert image_pool(FRAME) == 5 and key_size(FRAME) == 49  # 7 × 7 blocks of 5 × 5 (the last pixel dropped)
    assert image_pool(spaces.Box(0, 255, (3, 84, 84), np.uint8)) == 17  # channels first: 3 × 4 × 4 keys
    assert key_size(spaces.Box(0, 255, (3, 84, 84), np.uint8)) == 48
    assert image_pool(spaces.Box(-1, 1, (36, 36, 1), np.float32)) is None  # not an image for SB3
    rows = np.random.default_rng(0).integers(0, 256, (50, 36 * 36)) / 255.0
    keys = image_key(FRAME, rows)
    assert keys.shape == (50, 49)
    np.testing.assert_allclose(keys[0, 0], rows[0].reshape(36, 36)[:5, :5].mean() * 5)
    true = np.linalg.norm(rows[:, None] - rows[None], axis=-1)
    key = np.linalg.norm(keys[:, None] - keys[None], axis=-1)
    assert (key <= true + 1e-9).all() and (key < true).any()


def test_neighbour_distances_are_exact_frame_distances_in_normalised_units():
    buffer, frames = filled_buffer()
    np.random.seed(0)
    data = buffer.sample(40)
    flat = frames.reshape(len(frames), -1).astype(np.float64) / 255.0  # SB3's normalize_images
    for row, slot in enumerate(data.indices.numpy()):
        true = np.linalg.norm(flat - flat[slot], axis=1)
        true[slot] = np.inf  # never its own neighbour
        got = data.neighbour_distances[row].numpy()
        # δ_ij is the exact frame distance of each returned neighbour, sorted, never below the true r-th nearest.
        np.testing.assert_allclose(true[data.neighbour_indices[row].numpy()], got, rtol=1e-5, atol=1e-6)
        assert (np.diff(got) >= 0).all() and (got >= np.sort(true)[:6] - 1e-6).all()
    assert 0.0 <= buffer.exact_fraction <= 1.0
    near = buffer.neighbours(frames[:3], k=2)  # arbitrary query frames: themselves first, at distance 0
    np.testing.assert_array_equal(near.indices[:, 0].numpy(), [0, 1, 2])
    assert float(near.distances[:, 0].abs().max()) == 0.0
    assert buffer._keys.shape == (300, 49)


def test_neighbours_are_the_exact_nearest_frames_when_the_candidates_cover_the_ring():
    buffer, frames = filled_buffer(60, k=16)  # 4 (k + 1) = 68 candidates >= 60 frames: every row is re-ranked
    np.random.seed(0)
    data = buffer.sample(20)
    flat = frames.reshape(len(frames), -1).astype(np.float64) / 255.0
    for row, slot in enumerate(data.indices.numpy()):
        true = np.linalg.norm(flat - flat[slot], axis=1)
        true[slot] = np.inf
        np.testing.assert_allclose(data.neighbour_distances[row].numpy(), np.sort(true)[:16], rtol=1e-5, atol=1e-6)
    assert buffer.exact_fraction == 1.0


def test_image_buffers_refuse_metric_scale_and_frame_normalisation():
    with pytest.raises(ValueError, match="metric_scale is not supported with image observations"):
        NeighbourReplayBuffer(10, FRAME, ACTION, metric_scale=np.ones(49))
    buffer, _ = filled_buffer(20, k=2)
    env = VecNormalize(DummyVecEnv([lambda: gym.make("PixelPoint-v0")]), norm_obs=True, norm_reward=False)
    with pytest.raises(ValueError, match="VecNormalize.norm_obs=True. is not supported with image"):
        buffer.sample(4, env=env)


def test_the_frame_transfer_is_clipped_and_gaps_are_in_normalised_units():
    s = th.tensor([[[250, 10]]], dtype=th.uint8)
    s_j = th.tensor([[[100, 100]]], dtype=th.uint8)
    s2_j = th.tensor([[[120, 50]]], dtype=th.uint8)
    # ŝ' = clip(s_i + s'_j − s_j, 0, 255): 250 + 20 → 255, 10 − 50 → 0, in floats (no uint8 wrap-around).
    np.testing.assert_array_equal(intervals._transfer(s, s2_j, s_j).numpy(), [[[255.0, 0.0]]])
    gap = intervals.obs_gap(s, s_j, 2, units=1 / 255)
    np.testing.assert_allclose(gap.numpy(), [[[150 / 255, -90 / 255]]], rtol=1e-6)
    assert intervals.obs_gap({"f": s}, {"f": s_j}, 2, units={"f": 1.0}).flatten().tolist() == [150.0, -90.0]


def tiny_cnn_kwargs(as_dict: bool = False, **extra):
    extractor = {"cnn_output_dim": 16} if as_dict else {"features_dim": 16}  # CombinedExtractor's / NatureCNN's
    return {"net_arch": [16], "features_extractor_kwargs": extractor, **extra}


class FrameEnv(gym.Env):
    """PixelPoint-v0's frames (optionally in a Dict with its position) and its reward."""

    def __init__(self, as_dict: bool = False):
        self.inner = gym.make("PixelPoint-v0").unwrapped
        self.as_dict = as_dict
        box = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"frame": FRAME, "vec": box}) if as_dict else FRAME
        self.action_space = ACTION

    def _wrap(self, frame):
        return {"frame": frame, "vec": self.inner.state.astype(np.float32)} if self.as_dict else frame

    def reset(self, *, seed=None, options=None):
        frame, info = self.inner.reset(seed=seed)
        return self._wrap(frame), info

    def step(self, action):
        frame, reward, terminated, truncated, info = self.inner.step(action)
        return self._wrap(frame), reward, terminated, truncated, info


@pytest.mark.parametrize("as_dict", [False, True])
def test_cnn_and_multi_input_policies_train_save_load_and_predict(as_dict, tmp_path, no_random_actions):
    policy = "MultiInputPolicy" if as_dict else "CnnPolicy"
    model = LSDPG(
        policy, FrameEnv(as_dict), learning_starts=40, batch_size=16, neighbours={"virtual_batch_size": 16, "k": 4},
        buffer_size=500, policy_kwargs=tiny_cnn_kwargs(as_dict), seed=0,
    )  # fmt: skip
    no_random_actions(model).learn(80)
    assert model._n_updates > 0 and no_random_actions.calls == 80
    assert "lipschitz/actor" in model.logger.name_to_value and model.logger.name_to_value["knn/mean_distance"] > 0
    extractor = model.actor.features_extractor
    cnn = extractor if not as_dict else extractor.extractors["frame"]
    assert isinstance(cnn, NatureCNN)
    cnn_bound = certified_lipschitz(cnn.cnn) * certified_lipschitz(cnn.linear)
    assert features_extractor_lipschitz(extractor) == pytest.approx(max(cnn_bound, 1.0) if as_dict else cnn_bound)
    assert model.policy.certified_lipschitz() == pytest.approx(
        features_extractor_lipschitz(extractor) * certified_lipschitz(model.actor.mu)
    )
    obs, _ = FrameEnv(as_dict).reset(seed=3)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,)
    model.save(tmp_path / "model")
    loaded = LSDPG.load(tmp_path / "model", env=FrameEnv(as_dict))
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_a_dict_buffer_measures_frames_and_vectors_together():
    space = spaces.Dict({"frame": FRAME, "vec": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    frames, nexts = pixel_frames(60)
    buffer = NeighbourDictReplayBuffer(60, space, ACTION, n_neighbours=3)
    vecs = np.random.default_rng(2).uniform(-1, 1, (60, 2)).astype(np.float32)
    for frame, nxt, vec in zip(frames, nexts, vecs, strict=True):
        obs = {"frame": frame[None], "vec": vec[None]}
        buffer.add(obs, {"frame": nxt[None], "vec": vec[None]}, np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    assert buffer.key_dim == 49 + 2
    flat = np.concatenate([frames.reshape(60, -1) / 255.0, vecs], axis=1)
    near = buffer.neighbours({"frame": frames[:5], "vec": vecs[:5]}, k=15)  # 4 (k + 1) candidates: all 60 rows
    for row in range(5):
        true = np.sort(np.linalg.norm(flat - flat[row], axis=1))[:15]
        np.testing.assert_allclose(near.distances[row].numpy(), true, rtol=1e-5, atol=1e-6)


def test_normalize_images_false_is_refused_for_frames():
    with pytest.raises(ValueError, match="normalize_images=False is not supported"):
        LSDPG("CnnPolicy", FrameEnv(), policy_kwargs=tiny_cnn_kwargs(normalize_images=False))


@pytest.mark.parametrize(
    "make_env",
    [
        lambda: FakeImageEnv(action_dim=2, screen_height=36, screen_width=36, n_channels=3, discrete=False),
        lambda: FakeImageEnv(action_dim=2, screen_height=40, screen_width=36, discrete=False, channel_first=True),
        lambda: SimpleMultiObsEnv(discrete_actions=False),  # SB3's test_dict_env task: an image and a vector
    ],
    ids=["channels_last_rgb", "channels_first_gray", "sb3_multi_obs"],
)
def test_sb3s_own_image_envs(make_env, tmp_path, no_random_actions):
    env = make_env()
    policy = "MultiInputPolicy" if isinstance(env.observation_space, spaces.Dict) else "CnnPolicy"
    model = LSDPG(
        policy, env, learning_starts=30, batch_size=8, neighbours={"virtual_batch_size": 8, "k": 3}, buffer_size=200,
        policy_kwargs=tiny_cnn_kwargs(policy == "MultiInputPolicy"), seed=0,
    )  # fmt: skip
    no_random_actions(model).learn(50)
    assert model._n_updates > 0 and no_random_actions.calls == 50
    obs, _ = make_env().reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == env.action_space.shape
    model.save(tmp_path / "model")
    loaded = LSDPG.load(tmp_path / "model", env=make_env())
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], action, atol=1e-6)


def test_wide_vector_observations_get_reduced_keys_and_exact_distances():
    wide = spaces.Box(-1.0, 1.0, (200,), np.float32)  # wider than pykdtree's 127 dimensions
    buffer = NeighbourReplayBuffer(300, wide, ACTION, n_neighbours=4)
    assert buffer.key_dim == 64
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0, 0.05, (301, 200)), axis=0).astype(np.float32)  # trajectory-like rows
    for t in range(300):
        buffer.add(walk[t][None], walk[t + 1][None], np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    np.random.seed(0)
    data = buffer.sample(30)
    for row, slot in enumerate(data.indices.numpy()):
        true = np.linalg.norm(walk[:300].astype(np.float64) - walk[slot], axis=1)
        true[slot] = np.inf
        got = data.neighbour_distances[row].numpy()
        np.testing.assert_allclose(true[data.neighbour_indices[row].numpy()], got, rtol=1e-4, atol=1e-5)
    assert buffer.exact_fraction > 0.5  # smooth trajectories: the projection proves most answers
    # VecNormalize-like scaling is applied to the exact distances as well (metric_scale: per observation value).
    scaled = NeighbourReplayBuffer(300, wide, ACTION, n_neighbours=4, metric_scale=np.full(200, 2.0))
    for t in range(300):
        scaled.add(walk[t][None], walk[t + 1][None], np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])
    np.random.seed(0)
    twice = scaled.sample(30).neighbour_distances.numpy()
    np.testing.assert_allclose(twice, 2 * data.neighbour_distances.numpy(), rtol=1e-4)
    narrow = NeighbourReplayBuffer(10, spaces.Box(-1.0, 1.0, (105,), np.float32), ACTION)  # Ant-v5: stays exact
    assert narrow.key_dim == 105 and not narrow.reduced_keys
    with pytest.raises(ValueError, match="the neighbour key needs 200 dimensions"):
        NeighbourReplayBuffer(10, spaces.Discrete(200), ACTION)


def test_the_cost_aware_lsdpg_on_frames(no_random_actions):
    model = SafeLSDPG(
        "CnnPolicy", "PixelPoint-v0", cost_limit=1.0, learning_starts=40, batch_size=16,
        neighbours={"virtual_batch_size": 16, "k": 4}, buffer_size=500, policy_kwargs=tiny_cnn_kwargs(), seed=0,
    )  # fmt: skip
    no_random_actions(model).learn(80)
    assert model._n_updates > 0 and no_random_actions.calls == 80
    assert isinstance(model.policy.cost_critic.features_extractor, NatureCNN)
