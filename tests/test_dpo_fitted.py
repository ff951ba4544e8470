"""DPO with values fitted on the visited states (issue 39): the quadratic value, its value iteration by
hand, soundness against the true value of a linear policy, the estimated transfer's trust region."""

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import lipsafe  # noqa: F401 - registers the environments
from lipsafe.dpo import DPO
from lipsafe.dpo.fitted import fitted_value_iteration
from lipsafe.dpo.regression import DisplacementModel
from lipsafe.dpo.values import QuadraticValue

STABLE = {"initial_gain": [[-0.4, -1.2]], "bias": False}


def test_quadratic_value_fits_a_quadratic_and_bounds_it_over_boxes(rng):
    states = rng.uniform(-2, 2, size=(200, 2))
    M = np.array([[-2.0, 0.7], [0.7, 1.5]])  # indefinite: both curvature signs occur
    truth = 0.3 + states @ np.array([1.0, -0.5]) + np.einsum("bi,ij,bj->b", states, M, states)
    model = QuadraticValue(ridge=0.0)
    assert np.abs(truth - model.fit(states, truth)).max() < 1e-9  # fit returns the fitted values
    np.testing.assert_allclose(model.quadratic, M, atol=1e-9)
    for _ in range(50):
        centre, radius = rng.uniform(-2, 2, size=2), rng.uniform(0, 0.7, size=2)
        lower, upper = model.box_bounds(centre, radius)
        points = centre + rng.uniform(-1, 1, size=(300, 2)) * radius
        values = model(points)
        assert lower <= values.min() + 1e-9 and values.max() <= upper + 1e-9
    point = model.box_bounds(states[:5], np.zeros((5, 2)))
    np.testing.assert_allclose(point[0], truth[:5], atol=1e-9)
    np.testing.assert_allclose(point[1], truth[:5], atol=1e-9)
    with pytest.raises(RuntimeError, match="before fit"):
        QuadraticValue()(states)
    with pytest.raises(ValueError, match="value_ridge must be >= 0"):
        QuadraticValue(ridge=-1.0)


def test_fitted_value_iteration_by_hand():
    """Three 1-D states (a quadratic through them is exact there), γ = 0.5; candidates: stay, move right
    (from the last state into the sink), and an action whose successor is unknown.

    V2 = max(−0.5 + ½V2, 1 + ½·0) = 1;  V1 = max(−2 + ½V1, −1 + ½V2) = −0.5;  V0 = max(−1 + ½V0, 0 + ½V1) = −0.25.
    The unknown successor takes the lowest value seen, min V = −0.5.
    """
    states = np.array([[-1.0], [0.0], [1.0]])
    shifted = np.stack([states, np.array([[0.0], [1.0], [9.0]]), states], axis=1)  # (3, 3 candidates, 1)
    r = np.array([[-1.0, 0.0, -5.0], [-2.0, -1.0, -5.0], [-0.5, 1.0, -5.0]])
    boxes = {"r_lo": r, "r_up": r, "shifted": shifted, "radius": np.zeros_like(shifted)}
    to_sink = np.array([[False, False, False], [False, False, False], [False, True, False]])
    to_unknown = np.zeros((3, 3), bool)
    to_unknown[:, 2] = True
    model = QuadraticValue(ridge=0.0)
    solution = fitted_value_iteration(model, states, boxes, to_sink, to_unknown, 0.5, 500, 1e-12)
    np.testing.assert_allclose(solution.values, [-0.25, -0.5, 1.0], atol=1e-9)
    np.testing.assert_allclose(solution.q_lo[:, 1], [-0.25, -0.5, 1.0], atol=1e-9)
    np.testing.assert_allclose(solution.q_lo[:, 0], [-1.125, -2.25, 0.0], atol=1e-9)
    np.testing.assert_allclose(solution.q_lo[:, 2], -5.0 + 0.5 * -0.5, atol=1e-9)
    assert solution.residual < 1e-9
    # A successor box lowers the pessimistic end by γ (|g| r + max(0, −λ_min) r²) and raises the other end.
    boxes["radius"] = np.full_like(shifted, 0.1)
    boxed = fitted_value_iteration(QuadraticValue(ridge=0.0), states, boxes, to_sink, to_unknown, 0.5, 500, 1e-12)
    assert np.all(boxed.values[:2] < solution.values[:2] - 1e-6)
    assert boxed.values[2] == pytest.approx(1.0)  # its best action ends in the sink, worth 0 whatever the box
    assert np.all(boxed.q_up[:, 0] > boxed.q_lo[:, 0])


def test_fitted_interval_contains_the_true_value_of_the_current_policy():
    """Evaluation only (``n_candidates=1``: a state's own action): on the double integrator with a stable
    gain, ``V̂ ± ε̂ / (1 − γ)`` at every visited state contains ``−sᵀ P_K s`` (the Lyapunov solution)."""
    env = gym.make("DoubleIntegrator-v0").unwrapped
    gamma = 0.95
    model = DPO(
        "LinearPolicy", "DoubleIntegrator-v0", values="fitted", n_candidates=1, gamma=gamma, n_episodes=12,
        reward_function=env.reward, policy_kwargs=STABLE, seed=0,
    )  # fmt: skip
    model.learn(600)  # one iteration: its data and its value are the start gain's
    assert model._n_updates == 1
    np.testing.assert_allclose(model.policy.get_flat(), [-0.4, -1.2], atol=1e-2)  # own actions: (almost) no move
    K = np.array([[-0.4, -1.2]])
    closed = np.sqrt(gamma) * (env.A + env.B @ K)
    P = scipy.linalg.solve_discrete_lyapunov(closed.T, env.Q + K.T @ env.R @ K)
    states = model.memory["obs"]
    truth = -np.einsum("bi,ij,bj->b", states, P, states)
    half_width = model.value_residual / (1 - gamma)
    fitted = model.value_model(states)
    assert np.all(fitted - half_width <= truth + 1e-9), "the pessimistic bound exceeds the true value"
    assert np.all(truth <= fitted + half_width + 1e-9)
    assert half_width < 0.05 * np.abs(truth).max()  # and the interval says something


def test_estimated_transfer_trusts_its_model_only_within_the_data_span(rng):
    """One deterministic linear policy puts its data on a = θs: an action moved to another state leaves that
    plane, where the fit extrapolates; its pairs are untrusted (the unknown), its own pairs are not."""
    s = rng.uniform(-2, 2, size=(300, 2))
    a = s @ np.array([[-0.4], [-1.2]])
    model = DisplacementModel(ridge=1e-6).fit(s, a, s + 0.1 * s[:, ::-1] + a * [0.0, 1.0])
    assert model.max_leverage <= 1 + 1e-9
    on_plane = model.leverage(s[:10], a[:10])
    off_plane = model.leverage(s[:10], a[:10] + 0.5)
    assert np.all(on_plane <= model.max_leverage + 1e-9) and np.all(off_plane > 100 * model.max_leverage)
    dpo = DPO("LinearPolicy", "DoubleIntegrator-v0", transfer="estimated", values="fitted", seed=0)
    dpo.memory = {"obs": s, "actions": a, "rewards": -np.ones(300), "next_obs": s + 0.1,
                  "terminated": np.zeros(300, bool)}  # fmt: skip
    dpo.displacement_model.fit(s, a, s + 0.1)
    far = np.argmax(np.linalg.norm(s - s[0], axis=1))
    boxes = dpo._successor_boxes(np.array([0, 0]), np.array([0, far]))
    assert not boxes["untrusted"][0] and boxes["untrusted"][1]
    trusting = DPO("LinearPolicy", "DoubleIntegrator-v0", transfer="estimated", values="fitted", leverage_factor=np.inf)
    trusting.memory, trusting.displacement_model = dpo.memory, dpo.displacement_model
    assert not trusting._successor_boxes(np.array([0]), np.array([far]))["untrusted"].any()


def test_fitted_dpo_moves_the_gain_toward_lqr_without_a_random_action(tmp_path, no_random_actions):
    env = gym.make("DoubleIntegrator-v0").unwrapped
    optimum = -env.optimal_gain(0.99).reshape(-1)
    start = {"initial_gain": [[-0.6, -1.8]], "bias": False}
    model = no_random_actions(DPO(
        "LinearPolicy", "DoubleIntegrator-v0", values="fitted", lipschitz_delta=[[0, 1], [0, 0]],
        reward_function=env.reward, policy_kwargs=start, seed=0,
    ))  # fmt: skip
    before = np.linalg.norm(model.policy.get_flat() - optimum)
    model.learn(1500)
    after = np.linalg.norm(model.policy.get_flat() - optimum)
    assert after < 0.6 * before, (before, after)
    assert model.random_actions == 0 and model.grid is None
    model.save(tmp_path / "fitted")
    loaded = DPO.load(tmp_path / "fitted", env=gym.make("DoubleIntegrator-v0"), reward_function=env.reward)
    np.testing.assert_array_equal(loaded.value_model.quadratic, model.value_model.quadratic)
    loaded.learn(250, reset_num_timesteps=False)
    assert loaded.num_timesteps > model.num_timesteps


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"values": "tabular"}, "values must be 'grid' or 'fitted'"),
        ({"n_candidates": 0}, "n_candidates must be an integer >= 1"),
        ({"value_ridge": -1.0}, "value_ridge must be >= 0"),
        ({"leverage_factor": 0.0}, "leverage_factor must be > 0"),
    ],
)
def test_fitted_values_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DPO("LinearPolicy", "DoubleIntegrator-v0", **{"values": "fitted", **kwargs})
