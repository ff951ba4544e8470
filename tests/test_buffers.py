import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import lipsafe  # noqa: F401
from lipsafe.common.buffers import NeighbourDictReplayBuffer, NeighbourReplayBuffer
from lipsafe.common.neighbours import RingNeighbourIndex

BOX = spaces.Box(-np.inf, np.inf, (5,), np.float32)
ACTIONS = spaces.Box(-1, 1, (2,), np.float32)


def trajectory(n, dim, rng, n_envs=1):
    """Smooth random walks restarting near a common start, like replay data."""
    steps = rng.normal(scale=0.05, size=(n, n_envs, dim))
    steps[::50] = rng.normal(scale=0.01, size=(len(steps[::50]), n_envs, dim)) - 0.0  # restarts
    walk = np.cumsum(steps, axis=0)
    walk[::50] = 0.0 + rng.normal(scale=0.01, size=walk[::50].shape)
    return walk.astype(np.float32)


def fill(buffer, observations, rng, timeouts=False):
    n, n_envs = observations.shape[:2]
    for t in range(n):
        done = (rng.random(n_envs) < 0.05).astype(np.float32)
        infos = [{"TimeLimit.truncated": bool(timeouts and d)} for d in done]
        buffer.add(
            observations[t],
            observations[t] + 0.01,
            rng.uniform(-1, 1, (n_envs, 2)),
            rng.normal(size=n_envs),
            done,
            infos,
        )


def live_slots(buffer):
    return buffer._live_slots()


def stored_keys(buffer, scale=None):
    flat = buffer._flat_observations(np.arange(buffer.n_slots))
    return flat if scale is None else flat * scale


def brute_force(buffer, query_keys, k, exclude=None, scale=None):
    keys = stored_keys(buffer, scale)
    slots = live_slots(buffer)
    out_d, out_i = [], []
    for b, q in enumerate(query_keys):
        candidates = slots if exclude is None else slots[slots != exclude[b]]
        d = np.linalg.norm(keys[candidates] - q, axis=1)
        order = np.argsort(d, kind="stable")[:k]
        out_d.append(np.pad(d[order], (0, k - len(order)), constant_values=np.inf))
        out_i.append(np.pad(candidates[order], (0, k - len(order)), constant_values=-1))
    return np.array(out_d), np.array(out_i)


def check_samples_against_brute_force(buffer, batch=64, env=None, scale=None):
    samples = buffer.sample(batch, env=env)
    slots = samples.indices.numpy()
    keys = stored_keys(buffer, scale)
    d_exp, i_exp = brute_force(buffer, keys[slots], buffer.n_neighbours, exclude=slots, scale=None)
    d_got = samples.neighbour_distances.numpy()
    np.testing.assert_allclose(d_got, d_exp, rtol=1e-4, atol=1e-5)
    got = samples.neighbour_indices.numpy()
    assert not (got == slots[:, None]).any(), "a transition is never its own neighbour"
    live = set(live_slots(buffer).tolist())
    assert all(s in live for s in got[got >= 0].ravel()), "neighbours only from live slots"
    # Without ties, the index sets agree exactly.
    untied = np.all(np.diff(d_exp, axis=1) > 1e-4, axis=1)
    np.testing.assert_array_equal(got[untied], i_exp[untied])
    return samples


@pytest.mark.parametrize("data", ["uniform", "trajectory"])
def test_exact_against_brute_force_through_wrap_around(data, rng):
    buffer = NeighbourReplayBuffer(300, BOX, ACTIONS, device="cpu", n_neighbours=6, big_rebuild=64, small_rebuild=8)
    observations = (
        rng.uniform(-1, 1, (1000, 1, 5)).astype(np.float32) if data == "uniform" else trajectory(1000, 5, rng)
    )
    for start in range(0, 1000, 97):  # the index is built lazily at the first sample, then kept up to date
        fill(buffer, observations[start : start + 97], rng)
        check_samples_against_brute_force(buffer)
    assert buffer.full


def test_neighbour_cache_stays_exact_through_eviction_and_rebuilds(rng):
    buffer = NeighbourReplayBuffer(
        300, BOX, ACTIONS, device="cpu", n_neighbours=6, big_rebuild=64, small_rebuild=8, neighbour_cache=True
    )
    observations = trajectory(1000, 5, rng)
    fill(buffer, observations[:300], rng)
    for start in range(300, 1000, 7):  # few inserts between samples: rows are sampled again within a build
        fill(buffer, observations[start : start + 7], rng)
        for _ in range(3):
            check_samples_against_brute_force(buffer, batch=128)
    index = buffer._index
    assert 0 < index.cache_hits < index.cache_queries  # the cache answered some rows, the tree the others


def test_n_envs_timeouts_and_gathered_fields(rng):
    buffer = NeighbourReplayBuffer(
        240, BOX, ACTIONS, device="cpu", n_envs=3, n_neighbours=5, big_rebuild=32, small_rebuild=4
    )
    fill(buffer, trajectory(120, 5, rng, n_envs=3), rng, timeouts=True)  # wraps: 80 rows of 3 envs
    samples = check_samples_against_brute_force(buffer)
    rows, envs = np.divmod(samples.neighbour_indices.numpy(), 3)
    np.testing.assert_allclose(samples.neighbour_actions.numpy(), buffer.actions[rows, envs])
    np.testing.assert_allclose(samples.neighbour_rewards.numpy(), buffer.rewards[rows, envs])
    np.testing.assert_allclose(samples.neighbour_observations.numpy(), buffer.observations[rows, envs])
    np.testing.assert_allclose(samples.neighbour_next_observations.numpy(), buffer.next_observations[rows, envs])
    # Timeouts are not terminal, exactly as for the sampled transitions.
    expected_dones = buffer.dones[rows, envs] * (1 - buffer.timeouts[rows, envs])
    np.testing.assert_array_equal(samples.neighbour_dones.numpy(), expected_dones)
    assert buffer.timeouts.sum() > 0 and (expected_dones == 0).any()
    # The sampled transitions match their slots.
    srows, senvs = np.divmod(samples.indices.numpy(), 3)
    np.testing.assert_allclose(samples.observations.numpy(), buffer.observations[srows, senvs])


def test_missing_neighbours_are_masked(rng):
    buffer = NeighbourReplayBuffer(50, BOX, ACTIONS, device="cpu", n_neighbours=8)
    fill(buffer, trajectory(4, 5, rng), rng)
    samples = buffer.sample(10)
    assert samples.neighbour_mask.sum(dim=1).tolist() == [3] * 10  # 4 stored, minus the transition itself
    assert th.isinf(samples.neighbour_distances[~samples.neighbour_mask]).all()
    assert (samples.neighbour_indices[~samples.neighbour_mask] == -1).all()


def test_optimize_memory_usage_never_returns_the_invalid_row(rng):
    buffer = NeighbourReplayBuffer(
        100,
        BOX,
        ACTIONS,
        device="cpu",
        optimize_memory_usage=True,
        handle_timeout_termination=False,
        n_neighbours=6,
        big_rebuild=32,
        small_rebuild=4,
    )
    observations = trajectory(260, 5, rng)
    for start in range(0, 260, 37):
        fill(buffer, observations[start : start + 37], rng)
        samples = check_samples_against_brute_force(buffer)
        if buffer.full:
            assert not (samples.neighbour_indices == buffer.pos).any()
    rows = samples.neighbour_indices.numpy()
    np.testing.assert_allclose(samples.neighbour_next_observations.numpy(), buffer.observations[(rows + 1) % 100, 0])


def test_dict_observations(rng):
    space = spaces.Dict({"observation": spaces.Box(-5, 5, (3,)), "goal": spaces.Box(-5, 5, (2,))})
    buffer = NeighbourDictReplayBuffer(
        150, space, ACTIONS, device="cpu", n_neighbours=4, big_rebuild=32, small_rebuild=4
    )
    walk = trajectory(400, 5, rng)
    for t in range(400):
        obs = {"goal": walk[t, :, :2], "observation": walk[t, :, 2:]}
        buffer.add(obs, obs, rng.uniform(-1, 1, (1, 2)), np.zeros(1), np.zeros(1), [{}])
        if t % 90 == 89:
            samples = check_samples_against_brute_force(buffer)
    assert set(samples.neighbour_observations) == {"observation", "goal"}
    assert samples.neighbour_observations["goal"].shape == (64, 4, 2)
    query = {"observation": walk[:3, 0, 2:], "goal": walk[:3, 0, :2]}
    near = buffer.neighbours(query, k=2)
    d_exp, _ = brute_force(buffer, np.concatenate([walk[:3, 0, :2], walk[:3, 0, 2:]], axis=1), 2)
    np.testing.assert_allclose(near.distances.numpy(), d_exp, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"dict with keys \['goal', 'observation'\]"):
        buffer.neighbours({"observation": walk[:3, 0, 2:]})
    with pytest.raises(TypeError, match="use NeighbourDictReplayBuffer for Dict observations"):
        NeighbourReplayBuffer(10, space, ACTIONS)


def test_metric_scale(rng):
    scale = np.array([1.0, 10.0, 0.1, 1.0, 3.0])
    buffer = NeighbourReplayBuffer(
        200, BOX, ACTIONS, device="cpu", n_neighbours=5, metric_scale=scale, big_rebuild=32, small_rebuild=4
    )
    fill(buffer, trajectory(260, 5, rng), rng)
    samples = buffer.sample(40)
    keys = stored_keys(buffer, scale)
    slots = samples.indices.numpy()
    d_exp, _ = brute_force(buffer, keys[slots], 5, exclude=slots, scale=scale)
    np.testing.assert_allclose(samples.neighbour_distances.numpy(), d_exp, rtol=1e-4, atol=1e-5)


def test_vecnormalize_distances_in_normalised_units(rng):
    venv = VecNormalize(make_vec_env("HazardPointMass-v0", n_envs=1), clip_obs=1e6)
    buffer = NeighbourReplayBuffer(
        300, venv.observation_space, venv.action_space, device="cpu", n_neighbours=4, big_rebuild=64, small_rebuild=8
    )
    observations = trajectory(400, 4, rng)
    venv.obs_rms.update(observations[:, 0].astype(np.float64))
    for start in (0, 150, 300):
        fill(buffer, observations[start : start + 100], rng)
        # Statistics drift a little (keys are re-ranked exactly) or a lot (keys are rebuilt).
        venv.obs_rms.update(observations[start : start + 100, 0].astype(np.float64) * (1 + start / 100))
        samples = buffer.sample(32, env=venv)
        scale = 1 / np.sqrt(venv.obs_rms.var + venv.epsilon)
        slots = samples.indices.numpy()
        d_exp, _ = brute_force(buffer, stored_keys(buffer, scale)[slots], 4, exclude=slots, scale=scale)
        np.testing.assert_allclose(samples.neighbour_distances.numpy(), d_exp, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(
            samples.observations.numpy(), venv.normalize_obs(buffer.observations[slots, 0]), rtol=1e-5, atol=1e-5
        )


def test_small_drift_is_reranked_without_rebuild(rng):
    buffer = NeighbourReplayBuffer(300, BOX, ACTIONS, device="cpu", n_neighbours=4)
    fill(buffer, trajectory(200, 5, rng), rng)
    venv = VecNormalize(make_vec_env(lambda: gym.make("HazardPointMass-v0"), n_envs=1), clip_obs=1e6)
    venv.observation_space = BOX
    venv.obs_rms = type(venv.obs_rms)(shape=(5,))
    venv.obs_rms.var = np.array([1.0, 2.0, 0.5, 1.0, 1.0])
    buffer.sample(8, env=venv)
    index = buffer._index
    venv.obs_rms.var = venv.obs_rms.var * np.array([1.05, 1.0, 0.95, 1.0, 1.02])  # < 10 % drift
    samples = buffer.sample(64, env=venv)
    assert buffer._index is index  # re-ranked, not rebuilt
    scale = 1 / np.sqrt(venv.obs_rms.var + venv.epsilon)
    slots = samples.indices.numpy()
    d_exp, _ = brute_force(buffer, stored_keys(buffer, scale)[slots], 4, exclude=slots, scale=scale)
    np.testing.assert_allclose(samples.neighbour_distances.numpy(), d_exp, rtol=1e-4, atol=1e-5)


def test_pickle_round_trip_gives_identical_neighbours(rng):
    buffer = NeighbourReplayBuffer(300, BOX, ACTIONS, device="cpu", n_neighbours=6, big_rebuild=64, small_rebuild=8)
    fill(buffer, rng.uniform(-1, 1, (500, 1, 5)).astype(np.float32), rng)
    queries = rng.uniform(-1, 1, (20, 5)).astype(np.float32)
    buffer.annotate({"novelty": (np.float32, np.nan), "shield_refused": (bool, False)})
    buffer.novelty[:7, 0] = 0.5
    before = buffer.neighbours(queries)
    state = pickle.dumps(buffer)
    annotated = ("costs", "margins", "novelty", "shield_refused")
    annotations = sum(getattr(buffer, name).nbytes for name in annotated)
    assert len(state) < 2 * (buffer.observations.nbytes + buffer.next_observations.nbytes) + annotations  # no index
    restored = pickle.loads(state)
    assert restored._index is None
    assert restored.columns == ("novelty", "shield_refused") and restored.novelty[:7, 0].tolist() == [0.5] * 7
    after = restored.neighbours(queries)
    np.testing.assert_array_equal(before.indices.numpy(), after.indices.numpy())
    np.testing.assert_allclose(before.distances.numpy(), after.distances.numpy())
    # And it keeps working incrementally after the reload.
    fill(restored, rng.uniform(-1, 1, (50, 1, 5)).astype(np.float32), rng)
    check_samples_against_brute_force(restored)


def test_neighbours_of_arbitrary_states_and_bad_input(rng):
    buffer = NeighbourReplayBuffer(100, BOX, ACTIONS, device="cpu", n_neighbours=3)
    fill(buffer, trajectory(30, 5, rng), rng)
    queries = rng.normal(size=(7, 5)).astype(np.float32)
    near = buffer.neighbours(queries, k=4)
    d_exp, i_exp = brute_force(buffer, queries, 4)
    np.testing.assert_allclose(near.distances.numpy(), d_exp, rtol=1e-5)
    np.testing.assert_array_equal(near.indices.numpy(), i_exp)
    with pytest.raises(ValueError, match="k must be an integer >= 1, got 0"):
        buffer.neighbours(queries, k=0)
    with pytest.raises(ValueError, match="k=31 is larger than the 30 transitions stored"):
        buffer.neighbours(queries, k=31)
    with pytest.raises(ValueError, match=r"must have shape \(B, 5\), got \(7, 4\)"):
        buffer.neighbours(queries[:, :4])
    with pytest.raises(TypeError, match="must be a numeric array, got dtype <U1"):
        buffer.neighbours(np.full((2, 5), "a"))
    with pytest.raises(ValueError, match="n_neighbours must be an integer >= 1, got 0"):
        NeighbourReplayBuffer(10, BOX, ACTIONS, n_neighbours=0)
    with pytest.raises(ValueError, match="metric_scale must hold 5 finite positive values"):
        NeighbourReplayBuffer(10, BOX, ACTIONS, metric_scale=[1.0, 2.0])
    empty = NeighbourReplayBuffer(10, BOX, ACTIONS)
    with pytest.raises(ValueError, match="cannot sample from an empty replay buffer"):
        empty.sample(4)


def test_zero_copy_keys_for_float32_observations(rng):
    buffer = NeighbourReplayBuffer(100, BOX, ACTIONS, device="cpu", n_neighbours=3)
    fill(buffer, trajectory(30, 5, rng), rng)
    buffer.sample(4)
    assert np.shares_memory(buffer._keys, buffer.observations)


def test_ring_index_direct_use_against_brute_force(rng):
    keys = np.zeros((64, 3), dtype=np.float32)
    index = RingNeighbourIndex(keys, big_rebuild=16, small_rebuild=4)
    for step in range(300):
        slot = step % 64
        keys[slot] = rng.normal(size=3)
        index.insert(np.array([slot]))
        if step % 7 == 0 and step > 10:
            live = np.flatnonzero(index.live)
            query = rng.normal(size=(5, 3)).astype(np.float32)
            d, i = index.query(query, 4)
            brute = np.sort(np.linalg.norm(keys[live][None] - query[:, None], axis=-1), axis=1)[:, :4]
            np.testing.assert_allclose(d, brute, rtol=1e-5)
    index.remove(np.arange(0, 64, 2))
    d, i = index.query(rng.normal(size=(5, 3)).astype(np.float32), 8)
    assert (i % 2 == 1).all()


def test_ring_index_cache_with_overwrites_anywhere(rng):
    keys = rng.normal(size=(200, 3)).astype(np.float32)
    index = RingNeighbourIndex(keys, big_rebuild=50, small_rebuild=5, cache=True)
    index.insert(np.arange(200))
    for step in range(200):
        slot = rng.integers(200)  # not FIFO: a row's old neighbours stay live after it moves
        keys[slot] = rng.normal(size=3)
        index.insert(np.array([slot]))
        if step % 10 == 5:
            index.remove(rng.integers(200, size=3))
        queries = np.flatnonzero(index.live)[rng.integers(int(index.live.sum()), size=40)]
        d, _ = index.query(keys[queries], 5, exclude=queries)
        for b, q in enumerate(queries):
            others = np.flatnonzero(index.live)
            others = others[others != q]
            brute = np.sort(np.linalg.norm(keys[others] - keys[q], axis=1))[:5]
            np.testing.assert_allclose(d[b], brute, rtol=1e-5)
    assert 0 < index.cache_hits < index.cache_queries


def test_td3_trains_and_round_trips_with_the_neighbour_buffer(tmp_path):
    model = TD3(
        "MlpPolicy",
        "HazardPointMass-v0",
        replay_buffer_class=NeighbourReplayBuffer,
        replay_buffer_kwargs={"n_neighbours": 4},
        learning_starts=50,
        batch_size=32,
        policy_kwargs={"net_arch": [16]},
        seed=0,
        device="cpu",
    )
    model.learn(150)
    assert isinstance(model.replay_buffer, NeighbourReplayBuffer)
    queries = model.replay_buffer.observations[:10, 0]
    before = model.replay_buffer.neighbours(queries, k=3)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    after = model.replay_buffer.neighbours(queries, k=3)
    np.testing.assert_allclose(before.distances.numpy(), after.distances.numpy())
    model.learn(50, reset_num_timesteps=False)


def test_neighbour_buffers_carry_the_costs_of_samples_and_neighbours():
    rng = np.random.default_rng(0)
    box = NeighbourReplayBuffer(100, spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (1,)), n_neighbours=3)
    dict_space = spaces.Dict({"x": spaces.Box(-1, 1, (2,))})
    dicts = NeighbourDictReplayBuffer(100, dict_space, spaces.Box(-1, 1, (1,)), n_neighbours=3)
    for step in range(40):
        obs = rng.uniform(-1, 1, (1, 2))
        infos = [{"cost": float(step % 3)}]
        box.add(obs, obs, np.full((1, 1), step), np.zeros(1), np.zeros(1), infos)
        dicts.add({"x": obs}, {"x": obs}, np.full((1, 1), step), np.zeros(1), np.zeros(1), infos)
    for buffer in (box, dicts):
        batch = buffer.sample(16)
        steps = batch.actions[:, 0].long().numpy()  # the action holds the step that stored the row
        np.testing.assert_array_equal(batch.costs.numpy().reshape(-1), steps % 3)
        neighbour_steps = batch.neighbour_actions[..., 0].long().numpy()
        np.testing.assert_array_equal(batch.neighbour_costs.numpy(), neighbour_steps % 3)
        assert batch.costs.shape == (16, 1) and batch.neighbour_costs.shape == (16, 3)
    assert pickle.loads(pickle.dumps(box)).costs.sum() == box.costs.sum()


def test_a_learners_columns_exist_only_where_their_owner_does(tmp_path):
    """The buffer keeps what the task reports; each learner adds the columns it writes, also to a loaded buffer."""
    from lipsafe import LSDPG, SafeLSDPG
    from lipsafe.envs import cautious_edge_controller

    buffer = NeighbourReplayBuffer(8, BOX, ACTIONS, device="cpu", n_neighbours=2)
    assert buffer.columns == () and not hasattr(buffer, "novelty")
    with pytest.raises(ValueError, match="already has an attribute 'costs'"):
        buffer.annotate({"costs": (np.float32, 0.0)})
    buffer.annotate({"novelty": (np.float32, np.nan)})
    buffer.annotate({"novelty": (np.float64, 0.0)})  # kept as it is: a second owner's call adds nothing
    assert buffer.novelty.dtype == np.float32 and np.isnan(buffer.novelty).all()

    kwargs = {"learning_starts": 20, "batch_size": 16, "seed": 0, "device": "cpu"}
    plain = LSDPG("MlpPolicy", "CliffEdge-v0", **kwargs)
    plain.learn(25)
    assert plain.replay_buffer.columns == ()
    plain.save_replay_buffer(tmp_path / "buffer")
    optimistic = LSDPG("MlpPolicy", "CliffEdge-v0", exploration="optimistic", **kwargs)
    optimistic.learn(25)
    assert optimistic.replay_buffer.columns == ("novelty",)
    safe = SafeLSDPG("MlpPolicy", "CliffEdge-v0", certificate="env", initial_policy=cautious_edge_controller, **kwargs)
    safe.load_replay_buffer(tmp_path / "buffer")  # written by a learner without them
    safe.learn(25)
    assert set(safe.replay_buffer.columns) == {"shield_refused", "recovery_values", "replay_steps"}
    critic = SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, **kwargs)
    critic.learn(25)
    assert critic.replay_buffer.columns == ("shield_refused",)
