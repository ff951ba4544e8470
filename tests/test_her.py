"""NeighbourHerReplayBuffer against stable-baselines3's HerReplayBuffer, and LSDPG with it."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

import lipsafe  # noqa: F401 - registers GoalPoint-v0
from lipsafe import LSDPG, NeighbourHerReplayBuffer
from lipsafe.common.her import _interleaved

GOAL_ENV = "GoalPoint-v0"  # 30-step episodes, sparse reward -(|ag - g| > 0.1)


def buffers(n_envs=1, size=400, **kwargs):
    env = make_vec_env(GOAL_ENV, n_envs=n_envs, seed=0)
    spec = dict(
        buffer_size=size, observation_space=env.observation_space, action_space=env.action_space, env=env, n_envs=n_envs
    )
    return env, HerReplayBuffer(**spec, **kwargs), NeighbourHerReplayBuffer(**spec, n_neighbours=4, **kwargs)


def play(env, targets, steps, seed=0):
    """The same transitions into every buffer of ``targets`` (random actions from a fixed generator;
    GoalPoint's time limit truncates episodes, with ``TimeLimit.truncated`` in the infos)."""
    rng = np.random.default_rng(seed)
    env.seed(seed)
    obs = env.reset()
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (env.num_envs, 2)).astype(np.float32)
        next_obs, rewards, dones, infos = env.step(actions)
        stored_next = {k: v.copy() for k, v in next_obs.items()}
        for i, done in enumerate(dones):  # the true last observation, as SB3 stores it
            if done:
                for key in stored_next:
                    stored_next[key][i] = infos[i]["terminal_observation"][key]
        for buffer in targets:
            buffer.add(obs, stored_next, actions, rewards, dones, infos)
        obs = next_obs


def sample_with_seed(buffer, seed, *args, **kwargs):
    np.random.seed(seed)
    return buffer.sample(*args, **kwargs)


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
@pytest.mark.parametrize("queries", [0, None])
def test_same_relabelled_goals_and_rewards_as_sb3(strategy, queries):
    env, sb3, ours = buffers(n_envs=2, goal_selection_strategy=strategy)
    play(env, [sb3, ours], 150)  # 5 episodes per env, the last one incomplete
    for seed in range(3):
        expected = sample_with_seed(sb3, seed, 64)
        got = sample_with_seed(ours, seed, 64, n_neighbour_queries=queries)
        for key in expected.observations:
            assert th.equal(got.observations[key], expected.observations[key])
            assert th.equal(got.next_observations[key], expected.next_observations[key])
        for field in ("actions", "rewards", "dones"):
            assert th.equal(getattr(got, field), getattr(expected, field))
        # Relabelled rows really are relabelled (else the comparison above proves little).
        assert (got.observations["desired_goal"] != got.observations["achieved_goal"]).any()
        assert (got.rewards == 0).any() and (got.rewards == -1).any()


def test_neighbours_are_relabelled_with_their_querys_goal_and_reward_recomputed():
    env, _, ours = buffers(n_envs=2)
    play(env, [ours], 200)
    data = sample_with_seed(ours, 1, 40, n_neighbour_queries=10)
    n, k = data.neighbour_mask.shape
    assert (n, k) == (10, 4) and bool(data.neighbour_mask.all())
    rows, envs = np.divmod(data.neighbour_indices.numpy(), ours.n_envs)
    goal = data.observations["desired_goal"][:n].numpy()  # the queries' (possibly relabelled) goals
    for b in range(n):
        for j in range(k):
            r, e = rows[b, j], envs[b, j]
            np.testing.assert_array_equal(data.neighbour_observations["desired_goal"][b, j].numpy(), goal[b])
            np.testing.assert_array_equal(data.neighbour_next_observations["desired_goal"][b, j].numpy(), goal[b])
            np.testing.assert_array_equal(
                data.neighbour_observations["observation"][b, j].numpy(), ours.observations["observation"][r, e]
            )
            # The reward by hand: GoalPoint's sparse reward of the neighbour's next position for the query's goal.
            by_hand = -float(np.linalg.norm(ours.next_observations["achieved_goal"][r, e] - goal[b]) > 0.1)
            assert float(data.neighbour_rewards[b, j]) == by_hand
            # The distance is taken without the goal (which the neighbour now shares with its query).
            own = np.concatenate([data.observations[key][b].numpy() for key in ("achieved_goal", "observation")])
            near = np.concatenate([ours.observations[key][r, e] for key in ("achieved_goal", "observation")])
            assert float(data.neighbour_distances[b, j]) == pytest.approx(float(np.linalg.norm(own - near)), rel=1e-5)
    # At least one neighbour's stored reward differs from the recomputed one: it was not copied.
    stored = ours.rewards[rows, envs]
    assert (stored != data.neighbour_rewards.numpy()).any()


def test_a_strict_subset_of_queries_mixes_real_and_relabelled_rows():
    order = _interleaved(20, 80)
    assert sorted(order) == list(range(100))
    first = order[:10]
    assert (first < 20).sum() == 2  # real rows come first in SB3's batch: 2 of the first 10 queries
    env, sb3, ours = buffers()
    play(env, [sb3, ours], 120)
    expected = sample_with_seed(sb3, 0, 100)
    got = sample_with_seed(ours, 0, 100, n_neighbour_queries=10)
    assert th.equal(got.rewards, expected.rewards[th.as_tensor(order)])
    assert th.equal(got.observations["desired_goal"], expected.observations["desired_goal"][th.as_tensor(order)])


def test_truncated_episodes_are_not_terminal_and_unfinished_ones_not_sampled():
    env, _, ours = buffers()
    play(env, [ours], 45)  # one truncated episode of 30 steps, one unfinished
    assert ours.timeouts[:30].any() and not ours.dones[30:45].any()
    data = sample_with_seed(ours, 0, 200, n_neighbour_queries=20)
    assert float(data.dones.abs().sum()) == 0.0 and float(data.neighbour_dones.abs().sum()) == 0.0
    assert int(data.indices.max()) < 30  # samples only from the finished episode (SB3's rule) ...
    state = {key: ours.observations[key][40] for key in ours.observations}  # a state of the unfinished one
    near = ours.neighbours(state, k=4)
    assert int(near.indices.min()) >= 30  # ... neighbours from every stored transition, relabelled
    np.testing.assert_array_equal(near.observations["desired_goal"][0, 0].numpy(), state["desired_goal"][0])


def test_bad_input():
    box = spaces.Box(-1, 1, (2,))
    with pytest.raises(TypeError, match="achieved_goal"):
        NeighbourHerReplayBuffer(10, spaces.Dict({"observation": box}), box, env=None)
    env = make_vec_env(GOAL_ENV, n_envs=1)
    with pytest.raises(ValueError, match="goal_selection_strategy"):
        NeighbourHerReplayBuffer(10, env.observation_space, box, env=env, goal_selection_strategy="past")
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        NeighbourHerReplayBuffer(10, env.observation_space, box, env=env, optimize_memory_usage=True)


def lsdpg(env, **kwargs):
    return LSDPG(
        "MultiInputPolicy",
        env,
        replay_buffer_class=NeighbourHerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4),
        learning_starts=60,
        batch_size=32,
        neighbours={"virtual_batch_size": 64},
        policy_kwargs=dict(net_arch=[16, 16]),
        seed=0,
        **kwargs,
    )


def test_lsdpg_with_relabelling_trains_saves_and_loads_with_its_buffer(tmp_path, monkeypatch):
    env = make_vec_env(GOAL_ENV, n_envs=2, seed=0)
    model = lsdpg(env)
    queries = []
    sample = NeighbourHerReplayBuffer.sample

    def recording(self, batch_size, env=None, n_neighbour_queries=None):
        queries.append(n_neighbour_queries)
        return sample(self, batch_size, env, n_neighbour_queries)

    monkeypatch.setattr(NeighbourHerReplayBuffer, "sample", recording)
    model.learn(200)
    assert max(queries) == math.ceil(64 / model.neighbours.k)  # virtual_batch_size / K on neighbour updates
    monkeypatch.undo()
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    obs = env.reset()
    before, _ = model.predict(obs, deterministic=True)
    loaded = LSDPG.load(tmp_path / "model", env=env)
    loaded.load_replay_buffer(tmp_path / "buffer")  # SB3 sets the env and truncates the last episode
    assert isinstance(loaded.replay_buffer, NeighbourHerReplayBuffer) and loaded.replay_buffer.env is env
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(after, before, atol=1e-6)
    np.testing.assert_array_equal(
        loaded.replay_buffer.observations["desired_goal"], model.replay_buffer.observations["desired_goal"]
    )
    loaded.learn(100, reset_num_timesteps=False)  # samples relabelled neighbours after the round trip
    assert loaded.num_timesteps == 300


def test_lsdpg_with_sb3s_her_buffer_and_no_neighbour_term_trains():
    env = make_vec_env(GOAL_ENV, n_envs=1, seed=0)
    model = LSDPG(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, learning_starts=40, virtual_weight=0.0,
        proximal_coef=0.0, batch_size=16, policy_kwargs=dict(net_arch=[16]), seed=0,
    )  # fmt: skip
    model.learn(80)
    assert model._n_updates > 0
    with pytest.raises(TypeError, match="NeighbourHerReplayBuffer"):
        LSDPG("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer)
