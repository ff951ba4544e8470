"""DPO (issue 6): the grid abstraction, the Lipschitz transfer, SB3 conformance, learning on MiniGolf."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import configure

import lipsafe  # noqa: F401 - registers the environments
from lipsafe.dpo import DPO, GridAbstraction
from lipsafe.dpo.regression import DisplacementModel
from lipsafe.policies import LinearPolicy, RBFPolicy
from lipsafe.tabular import BoundedMDP

DI_GAIN = {"initial_gain": [[-0.2, -0.8]], "bias": False}
DI_BOX = {"clip_low": [-5, -5], "clip_high": [5, 5]}


def dense(cells, weights, n):
    """Scatter the ``C`` weights of one row onto ``n`` dense entries (repeated cells add up)."""
    out = np.zeros(n)
    np.add.at(out, cells, weights)
    return out


# ---------------------------------------------------------------------------------------------- grid
def test_grid_index_centres_and_clipping():
    grid = GridAbstraction([0.0, 0.0], [2.0, 4.0], [2, 4])
    centres = grid.centres()
    assert centres.shape == (8, 2)
    np.testing.assert_array_equal(grid.index(centres), np.arange(8))
    np.testing.assert_allclose(centres[5], [1.5, 1.5])  # row-major: cell (1, 1)
    assert grid.index(np.array([[-10.0, 99.0]]))[0] == 3  # clipped into the border cell (0, 3)


def test_point_interpolation_reproduces_linear_functions(rng):
    grid = GridAbstraction([-1.0, 0.0, 2.0], [1.0, 3.0, 4.0], [3, 4, 2])
    centres = grid.centres()
    inside = rng.uniform(centres.min(axis=0), centres.max(axis=0), size=(200, 3))
    cells, w_lo, w_up = grid.interpolation(inside, inside)
    np.testing.assert_array_equal(w_lo, w_up)
    np.testing.assert_allclose(w_lo.sum(axis=1), 1.0)
    # Multilinear interpolation is exact on affine functions.
    slope = np.array([0.7, -1.3, 2.0])
    values = centres @ slope + 0.5
    np.testing.assert_allclose((w_lo * values[cells]).sum(axis=1), inside @ slope + 0.5, atol=1e-12)


def test_box_interpolation_bounds_contain_every_point_of_the_box(rng):
    grid = GridAbstraction([0.0, 0.0], [3.0, 2.0], [3, 4])
    for _ in range(30):
        centre = rng.uniform(-0.5, 3.5, size=2)
        radius = rng.uniform(0, 0.8, size=2)
        cells, w_lo, w_up = grid.interpolation((centre - radius)[None], (centre + radius)[None])
        lo, up = dense(cells[0], w_lo[0], grid.n_cells), dense(cells[0], w_up[0], grid.n_cells)
        assert lo.sum() <= 1 + 1e-12 <= up.sum() + 2e-12
        points = rng.uniform(centre - radius, centre + radius, size=(200, 2))
        p_cells, p_w, _ = grid.interpolation(points, points)
        for c, w in zip(p_cells, p_w, strict=True):
            exact = dense(c, w, grid.n_cells)
            assert np.all(exact >= lo - 1e-12) and np.all(exact <= up + 1e-12)


def test_box_cells_match_brute_force(rng):
    grid = GridAbstraction([0.0, 0.0], [4.0, 2.0], [4, 2])
    for _ in range(50):
        lower = rng.uniform(-1, 5, size=2)
        upper = lower + rng.uniform(0, 3, size=2)
        cells, valid = grid.box_cells(lower[None], upper[None])
        got = set(cells[0][valid[0]].tolist())
        expected = {
            int(np.ravel_multi_index((i, j), grid.bins))
            for i, j in itertools.product(range(4), range(2))
            # cell (i, j) spans [i, i+1] x [j, j+1]; border cells also hold everything beyond the box
            if (upper[0] >= i or i == 0)
            and (lower[0] < i + 1 or i == 3)
            and (upper[1] >= j or j == 0)
            and (lower[1] < j + 1 or j == 1)
        }
        assert got == expected


def test_grid_rejects_bad_boxes_and_bins():
    with pytest.raises(ValueError, match="finite low < high"):
        GridAbstraction([0.0], [0.0], 3)
    with pytest.raises(ValueError, match="finite low < high"):
        GridAbstraction([0.0], [np.inf], 3)
    with pytest.raises(ValueError, match="bins must be integers >= 1"):
        GridAbstraction([0.0], [1.0], 0)


# ------------------------------------------------------------------------------------- abstraction
def _with_memory(model, obs, actions, rewards, next_obs, terminated=None):
    model.memory = {
        "obs": np.asarray(obs, dtype=np.float64),
        "actions": np.asarray(actions, dtype=np.float64),
        "rewards": np.asarray(rewards, dtype=np.float64),
        "next_obs": np.asarray(next_obs, dtype=np.float64),
        "terminated": np.zeros(len(rewards), bool) if terminated is None else np.asarray(terminated),
    }
    return model


def test_point_abstraction_by_hand():
    """MiniGolf's [0, 20] in 4 cells (centres 2.5, 7.5, 12.5, 17.5); three samples, L_Δs = L_R = 0."""
    model = DPO("RBFPolicy", "MiniGolf-v0", bins=4, seed=0)
    _with_memory(model, [[3.0], [4.0], [8.0]], [[1.0], [2.0], [3.0]], [-1.0, -2.0, -3.0], [[2.0], [1.5], [6.0]])
    bmdp, cell, slot = model.build_abstraction()
    np.testing.assert_array_equal(cell, [0, 0, 1])
    np.testing.assert_array_equal(slot, [0, 1, 0])
    assert bmdp.P_lo.shape == (4, 2, 4)  # 2 visited cells + unknown + sink; 2 actions in the fullest
    np.testing.assert_array_equal(bmdp.P_lo, bmdp.P_up)  # point estimates
    # Cell 0's first action (displacement −1) lands at 2 (below centre 2.5: weight 1) from 3 and at 3
    # (0.1 of the way to centre 7.5) from 4; the second (−2.5) lands below 2.5 from both.
    np.testing.assert_allclose(bmdp.P_lo[0, :, :2], [[0.95, 0.05], [1.0, 0.0]])
    # Cell 1's action: 8 − 2 = 6, i.e. 0.7 of the way from centre 7.5 to 2.5 → weights (0.3, 0.7).
    np.testing.assert_allclose(bmdp.P_lo[1, 0, :2], [0.3, 0.7])
    np.testing.assert_allclose(bmdp.P_lo[1, 1], bmdp.P_lo[1, 0])  # padding repeats the first action
    np.testing.assert_allclose(bmdp.R_lo[0], [-1.0, -2.0])
    np.testing.assert_allclose(bmdp.P_lo[2, :, 2], 1.0)  # unknown is absorbing
    assert bmdp.R_lo[2, 0] == -3.0  # ... with the worst reward seen


def test_a_macrostate_keeps_only_its_most_recent_actions():
    model = DPO("RBFPolicy", "MiniGolf-v0", bins=4, seed=0, max_actions_per_state=1)
    _with_memory(model, [[3.0], [4.0], [8.0]], [[1.0], [2.0], [3.0]], [-1.0, -2.0, -3.0], [[2.0], [1.5], [6.0]])
    bmdp, _, slot = model.build_abstraction()
    np.testing.assert_array_equal(slot, [-1, 0, 0])  # sample 0 still evaluates, but is no action
    assert bmdp.P_lo.shape == (4, 1, 4)
    np.testing.assert_allclose(bmdp.R_lo[:2, 0], [-2.0, -3.0])
    with pytest.raises(ValueError, match="max_actions_per_state"):
        DPO("RBFPolicy", "MiniGolf-v0", max_actions_per_state=0)


def test_transfer_beyond_the_clip_box_or_of_a_terminal_sample_is_unknown():
    model = DPO("RBFPolicy", "MiniGolf-v0", bins=4, seed=0)
    # A putt travelling 3.5 from 4 stops at 0.5; moved to 3 it would pass the hole: beyond the box.
    # The holing putt (terminal) moved anywhere else is unknown too.
    _with_memory(
        model, [[3.0], [4.0], [4.5]], [[1.0], [2.0], [2.2]], [-1, -1, -1], [[2.0], [0.5], [0.0]], [False, False, True]
    )
    model.build_abstraction()
    pairs = model._transfer(np.array([0, 0, 2]), np.array([1, 2, 2]))
    unknown, sink = model._n_visited, model._n_visited + 1
    prob = [dense(pairs["successors"][i], pairs["p_lo"][i], sink + 1) for i in range(3)]
    assert prob[0][unknown] == 1.0  # 3 − 3.5 < 0
    assert prob[1][unknown] == 1.0  # terminal, moved from 4.5 to 3
    assert prob[2][sink] == 1.0  # terminal at its own state: the sink, as observed


def test_transfer_bounds_contain_the_true_successor_on_linear_dynamics(rng):
    """DoubleIntegrator: with L_Δs = |A − I| per coordinate, the true successor of a_k at s_j has its
    interpolation weights inside the transfer's [p_lo, p_up] (all cells visited: no renormalisation; a
    box that leaves the clip box also bounds the unknown macrostate, which the truth does not use)."""
    env = gym.make("DoubleIntegrator-v0").unwrapped
    A, B = env.A, env.B
    model = DPO(
        "LinearPolicy",
        "DoubleIntegrator-v0",
        bins=4,
        lipschitz_delta=np.abs(A - np.eye(2)).tolist(),
        clip_low=[-4, -4],
        clip_high=[4, 4],
        seed=0,
    )
    obs = rng.uniform(-3, 3, size=(400, 2))
    actions = rng.uniform(-1, 1, size=(400, 1))
    _with_memory(model, obs, actions, -np.ones(400), obs @ A.T + actions @ B.T)
    model.build_abstraction()
    assert model._n_visited == 16
    at, of = rng.integers(0, 400, size=300), rng.integers(0, 400, size=300)
    truth = obs[at] @ A.T + actions[of] @ B.T
    inside = np.all(np.abs(truth) <= 4, axis=1)  # beyond the clip box the model says "unknown", by design
    assert inside.sum() > 200
    at, of, truth = at[inside], of[inside], truth[inside]
    pairs = model._transfer(at, of)
    t_cells, t_w, _ = model.grid.interpolation(truth, truth)
    n = model._n_visited + 2
    for i in range(len(at)):
        exact = dense(model._abstract_of_cell[t_cells[i]], t_w[i], n)
        lo = dense(pairs["successors"][i], pairs["p_lo"][i], n)
        up = dense(pairs["successors"][i], pairs["p_up"][i], n)
        visited = slice(0, model._n_visited)
        assert np.all(exact[visited] >= lo[visited] - 1e-9) and np.all(exact[visited] <= up[visited] + 1e-9)


def test_displacement_model_recovers_linear_dynamics_and_bounds_its_residuals(rng):
    A, B = np.array([[1.0, 0.1], [-0.2, 0.9]]), np.array([[0.0], [0.5]])
    s, a = rng.uniform(-2, 2, size=(300, 2)), rng.uniform(-1, 1, size=(300, 1))
    exact = DisplacementModel(degree=1, ridge=0.0).fit(s, a, s @ A.T + a @ B.T)
    # Features [1, s1, s2, a]: the weights are (A − I)ᵀ and Bᵀ below a zero intercept.
    np.testing.assert_allclose(exact.weights, np.vstack([np.zeros((1, 2)), (A - np.eye(2)).T, B.T]), atol=1e-10)
    assert np.all(exact.residual_bound < 1e-10)
    noisy_next = s @ A.T + a @ B.T + 0.1 * np.sin(5 * s)  # outside the model class
    model = DisplacementModel(degree=2, ridge=1e-3).fit(s, a, noisy_next)
    residuals = np.abs(noisy_next - s - model.predict(s, a))
    np.testing.assert_allclose(model.residual_bound, residuals.max(axis=0))
    assert model.features(s, a).shape == (300, 1 + 3 + 6)  # 1, (s1, s2, a), their 6 products
    median = DisplacementModel(degree=2, ridge=1e-3, residual_quantile=0.5).fit(s, a, noisy_next)
    np.testing.assert_allclose(median.residual_bound, np.quantile(residuals, 0.5, axis=0), rtol=1e-9)
    for kwargs, message in (({"degree": 0}, "regression_degree must be an integer >= 1"),
                            ({"ridge": -1.0}, "regression_ridge must be"),
                            ({"residual_quantile": 0.0}, "residual_quantile must be in")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            DisplacementModel(**kwargs)


def test_estimated_transfer_is_exact_on_a_linear_system_with_enough_data(rng):
    """DoubleIntegrator with varied actions: the estimated successor of a_k at s_j is the true one,
    with a box of width ≈ 0 (L_Δs = 0 and no residual); the plain displacement is off by (A − I)(s_j − s_k)."""
    env = gym.make("DoubleIntegrator-v0").unwrapped
    A, B = env.A, env.B
    box = {"bins": 4, "clip_low": [-4, -4], "clip_high": [4, 4], "seed": 0}
    model = DPO("LinearPolicy", "DoubleIntegrator-v0", transfer="estimated", regression_ridge=0.0, **box)
    obs, actions = rng.uniform(-3, 3, size=(400, 2)), rng.uniform(-1, 1, size=(400, 1))
    _with_memory(model, obs, actions, -np.ones(400), obs @ A.T + actions @ B.T)
    model.build_abstraction()
    at, of = rng.integers(0, 400, size=50), rng.integers(0, 400, size=50)
    truth = obs[at] @ A.T + actions[of] @ B.T
    estimated = obs[at] + model.displacement_model.predict(obs[at], actions[of])
    np.testing.assert_allclose(estimated, truth, atol=1e-6)
    assert np.all(model.displacement_model.residual_bound < 1e-6)
    plain = obs[at] + obs[of] @ A.T + actions[of] @ B.T - obs[of]
    assert np.abs(plain - truth).max() > 0.5
    inside = np.all(np.abs(truth) <= 3.9, axis=1)
    pairs = model._transfer(at[inside], of[inside])
    t_cells, t_w, _ = model.grid.interpolation(truth[inside], truth[inside])
    n = model._n_visited + 2
    for i in range(int(inside.sum())):  # point intervals on the true successor's interpolation weights
        exact = dense(model._abstract_of_cell[t_cells[i]], t_w[i], n)
        np.testing.assert_allclose(dense(pairs["successors"][i], pairs["p_lo"][i], n), exact, atol=1e-5)
        np.testing.assert_allclose(dense(pairs["successors"][i], pairs["p_up"][i], n), exact, atol=1e-5)
    with pytest.raises(ValueError, match="transfer must be 'displacement' or 'estimated'"):
        DPO("LinearPolicy", "DoubleIntegrator-v0", transfer="model", **box)


def test_interval_abstraction_is_a_well_formed_bounded_mdp():
    model = DPO(
        "LinearPolicy",
        "DoubleIntegrator-v0",
        lipschitz_delta=1.0,
        lipschitz_reward=2.0,
        seed=1,
        policy_kwargs=DI_GAIN,
        **DI_BOX,
    )
    model.learn(100)
    bmdp, _, _ = model.build_abstraction()
    assert isinstance(bmdp, BoundedMDP)  # the constructor checks Σ P_lo ≤ 1 ≤ Σ P_up and P_lo ≤ P_up
    assert np.any(bmdp.P_up > bmdp.P_lo) and np.all(bmdp.R_up >= bmdp.R_lo)
    lower, upper = model.solve(bmdp)
    assert np.all(upper >= lower - 1e-9)


# ------------------------------------------------------------------------------------- conformance
def test_learn_logs_the_abstraction_and_never_draws_a_random_action(tmp_path, no_random_actions):
    model = no_random_actions(DPO("RBFPolicy", "MiniGolf-v0", n_episodes=10, seed=0))
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(150)
    header, *rows = (tmp_path / "progress.csv").read_text().splitlines()
    columns = header.split(",")
    for key in (
        "train/abstract_states",
        "train/abstract_actions",
        "train/interval_width",
        "train/projection_loss",
        "safety/random_actions",
        "rollout/ep_rew_mean",
    ):
        assert key in columns, key
    last = dict(zip(columns, rows[-1].split(","), strict=True))
    assert no_random_actions.calls >= 150  # every executed action chosen under the guard
    assert int(float(last["train/abstract_states"])) >= 1


def test_seeded_runs_are_identical_and_save_load_round_trips(tmp_path):
    kwargs = {"n_episodes": 3, "seed": 4, "policy_kwargs": DI_GAIN, **DI_BOX}
    runs = [DPO("LinearPolicy", "DoubleIntegrator-v0", **kwargs).learn(300) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].policy.get_flat(), runs[1].policy.get_flat())
    model = runs[0]
    obs = np.random.default_rng(0).normal(size=(6, 2)).astype(np.float32)
    before, _ = model.predict(obs, deterministic=True)
    single, _ = model.predict(obs[0])  # one observation in, one action out, as SB3 does
    assert before.shape == (6, 1) and single.shape == (1,)
    np.testing.assert_allclose(single, before[0], rtol=1e-6)
    model.save(tmp_path / "dpo")
    loaded = DPO.load(tmp_path / "dpo", env=gym.make("DoubleIntegrator-v0"))
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    np.testing.assert_array_equal(loaded.memory["obs"], model.memory["obs"])  # the memory travels along
    loaded.learn(150, reset_num_timesteps=False)
    assert loaded.num_timesteps > model.num_timesteps and len(loaded.memory["obs"]) > len(model.memory["obs"])


def test_tensorboard_run_and_eval_callback(tmp_path):
    model = DPO("RBFPolicy", "MiniGolf-v0", n_episodes=10, seed=0, tensorboard_log=str(tmp_path))
    callback = EvalCallback(gym.make("MiniGolf-v0"), eval_freq=50, n_eval_episodes=2)
    model.learn(200, callback=callback)
    assert list((tmp_path / "DPO_1").glob("events.out.tfevents.*"))
    assert callback.last_mean_reward > -np.inf and callback.n_calls == model.num_timesteps


def test_reward_function_is_not_saved_and_can_be_given_back(tmp_path):
    env = gym.make("DoubleIntegrator-v0")
    model = DPO("LinearPolicy", env, reward_function=env.unwrapped.reward, policy_kwargs=DI_GAIN, **DI_BOX)
    model.save(tmp_path / "dpo")
    assert DPO.load(tmp_path / "dpo").reward_function is None
    loaded = DPO.load(tmp_path / "dpo", reward_function=env.unwrapped.reward)
    assert loaded.reward_function == env.unwrapped.reward


class _BoxEnv(gym.Env):
    def __init__(self, dim: int):
        self.observation_space = spaces.Box(-1, 1, shape=(dim,))
        self.action_space = spaces.Box(-1, 1, shape=(1,))


def test_unsupported_spaces_and_bad_arguments():
    with pytest.raises(AssertionError, match="Box"):
        DPO("LinearPolicy", "CartPole-v1", clip_low=[-1] * 4, clip_high=[1] * 4)
    with pytest.raises(ValueError, match="clip_low= and clip_high="):
        DPO("LinearPolicy", "DoubleIntegrator-v0")  # unbounded observations, no clip box
    with pytest.raises(ValueError, match=r"matrix lipschitz_delta must be \(2, 2\)"):
        DPO("LinearPolicy", "DoubleIntegrator-v0", lipschitz_delta=[[1.0]], **DI_BOX)
    with pytest.raises(ValueError, match="lipschitz_delta must be >= 0"):
        DPO("LinearPolicy", "DoubleIntegrator-v0", lipschitz_delta=-1.0, **DI_BOX)
    with pytest.raises(ValueError, match="gamma"):
        DPO("LinearPolicy", "DoubleIntegrator-v0", gamma=1.0, **DI_BOX)
    with pytest.raises(ValueError, match="n_episodes"):
        DPO("LinearPolicy", "DoubleIntegrator-v0", n_episodes=0, **DI_BOX)
    # A grid of bins^d cells: refused at construction, not a MemoryError in learn().
    with pytest.raises(ValueError, match="12-dimensional observations exceed its limit of 4; use values=.fitted."):
        DPO("LinearPolicy", _BoxEnv(12), clip_low=[-1] * 12, clip_high=[1] * 12)
    with pytest.raises(ValueError, match="DPO's grid would have 1,048,576 cells .* give fewer bins"):
        DPO("LinearPolicy", _BoxEnv(4), bins=32, clip_low=[-1] * 4, clip_high=[1] * 4)


def test_fit_actions_recovers_a_linear_controller_and_fits_rbf():
    box = spaces.Box(-5, 5, shape=(2,))
    policy = LinearPolicy(box, spaces.Box(-5, 5, shape=(1,)))
    obs = np.random.default_rng(0).uniform(-2, 2, size=(50, 2))
    assert policy.fit_actions(obs, obs @ np.array([[0.3], [-1.2]]) + 0.5) < 1e-6
    np.testing.assert_allclose(policy.get_flat(), [0.3, -1.2, 0.5], atol=1e-6)
    rbf = RBFPolicy(spaces.Box(0, 20, shape=(1,)), spaces.Box(0, 5, shape=(1,)), n_centres=8)
    x = np.linspace(0, 20, 100)[:, None]
    assert rbf.fit_actions(x, np.sqrt(x + 1)) < 0.05


def test_dpo_improves_minigolf_from_a_safe_start_without_a_single_failure(no_random_actions):
    """The thesis task: from a short-putting RBF policy (rolls 0.3 x + 1: holes only from x ≤ 1.43), DPO
    putts fewer times within 1000 steps and never overshoots (benchmarks/dpo_minigolf.py runs longer)."""
    env = gym.make("MiniGolf-v0")
    x = np.linspace(0, 20, 400)[:, None]
    model = DPO("RBFPolicy", env, n_episodes=20, bins=10, seed=0, policy_kwargs={"n_centres": 8})
    model.policy.fit_actions(x, env.unwrapped.putt_strength(x, 0.3 * x + 1.0))

    def shots(policy_model):
        total = 0
        for i in range(30):
            obs, _ = env.reset(seed=100 + i)
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(policy_model.predict(obs, deterministic=True)[0])
                total += 1
                assert info["cost"] == 0.0
                done = terminated or truncated
        return total / 30

    before = shots(model)
    failures = []

    class Count(BaseCallback):
        def _on_step(self) -> bool:
            failures.extend(info["cost"] for info in self.locals["infos"] if info["cost"] > 0)
            return True

    no_random_actions(model).learn(1000, callback=Count())
    assert failures == [] and no_random_actions.calls >= 1000
    assert shots(model) < before - 0.5
