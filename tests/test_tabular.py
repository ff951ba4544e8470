"""Tabular DP and Interval Value Iteration: closed forms, agreement, brute force over sampled MDPs, bad input."""

import numpy as np
import pytest

from lipsafe.tabular import (
    BoundedMDP,
    FiniteMDP,
    extremal_transitions,
    interval_value_iteration,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)


def two_state_mdp(gamma=0.9):
    """State 0: 'stay' (reward 1, stays) or 'go' (reward 0, to state 1); state 1 absorbing with reward 2."""
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = 1.0
    P[0, 1, 1] = 1.0
    P[1, :, 1] = 1.0
    R = np.array([[1.0, 0.0], [2.0, 2.0]])
    return FiniteMDP(P, R, gamma)


def random_mdp(rng, n_states=3, n_actions=2, gamma=0.9):
    P = rng.dirichlet(np.ones(n_states), size=(n_states, n_actions))
    return FiniteMDP(P, rng.normal(size=(n_states, n_actions)), gamma)


def test_dp_closed_form_on_two_states():
    mdp = two_state_mdp()
    # V(1) = 2/(1−γ) = 20; staying: V(0) = 1/(1−γ) = 10; going: V(0) = 0 + γ·20 = 18 → go is optimal.
    np.testing.assert_allclose(policy_evaluation(mdp, np.array([0, 0])), [10.0, 20.0])
    np.testing.assert_allclose(policy_evaluation(mdp, np.array([1, 0])), [18.0, 20.0])
    for result in (value_iteration(mdp), policy_iteration(mdp)):
        assert result.converged
        np.testing.assert_allclose(result.values, [18.0, 20.0], atol=1e-6)
        assert result.policy[0] == 1
    stochastic = np.array([[0.5, 0.5], [1.0, 0.0]])  # V(0) = 0.5 + 0.9 (0.5 V(0) + 0.5·20) → V(0) = 9.5/0.55
    np.testing.assert_allclose(policy_evaluation(mdp, stochastic)[0], 9.5 / 0.55)


def test_value_and_policy_iteration_agree_on_random_mdps(rng):
    for _ in range(20):
        mdp = random_mdp(rng, n_states=4, n_actions=3)
        vi, pi = value_iteration(mdp, tol=1e-10), policy_iteration(mdp)
        np.testing.assert_allclose(vi.values, pi.values, atol=1e-8)
        np.testing.assert_allclose(policy_evaluation(mdp, vi.policy), pi.values, atol=1e-8)
    capped = value_iteration(random_mdp(rng), tol=1e-12, max_iterations=3)
    assert not capped.converged and capped.iterations == 3


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"P": np.full((2, 1, 2), 0.6)}, "sum to 1"),
        ({"gamma": 1.0}, r"gamma must be in \[0, 1\)"),
        ({"R": np.zeros((3, 1))}, "R must have shape"),
        ({"P": np.full((2, 1, 3), 1 / 3)}, r"shape \(S, A, S\)"),
    ],
)
def test_invalid_mdps_name_the_problem(kwargs, match):
    args = {"P": np.full((2, 1, 2), 0.5), "R": np.zeros((2, 1)), "gamma": 0.9, **kwargs}
    with pytest.raises(ValueError, match=match):
        FiniteMDP(**args)


def bounded_around(mdp, rng, width=0.15, reward_width=0.3):
    P_lo = np.clip(mdp.P - rng.uniform(0, width, mdp.P.shape), 0, 1)
    P_up = np.clip(mdp.P + rng.uniform(0, width, mdp.P.shape), 0, 1)
    R_lo = mdp.R - rng.uniform(0, reward_width, mdp.R.shape)
    R_up = mdp.R + rng.uniform(0, reward_width, mdp.R.shape)
    return BoundedMDP(P_lo, P_up, R_lo, R_up, mdp.gamma)


def sample_inside(bmdp, rng):
    """An exact MDP inside the bounds: a random convex mix of greedy fills in random orders, random rewards."""
    vertices = []
    for _ in range(3):
        order = rng.permutation(bmdp.n_states)
        vertices.append(extremal_transitions(bmdp.P_lo, bmdp.P_up, order.astype(float), minimise=True))
    weights = rng.dirichlet(np.ones(3))
    P = np.tensordot(weights, np.stack(vertices), axes=1)
    R = rng.uniform(bmdp.R_lo, bmdp.R_up)
    return FiniteMDP(P, R, bmdp.gamma)


def test_extremal_transitions_are_inside_the_bounds_and_extremal(rng):
    bmdp = bounded_around(random_mdp(rng, n_states=5), rng)
    values = rng.normal(size=5)
    low = extremal_transitions(bmdp.P_lo, bmdp.P_up, values, minimise=True)
    high = extremal_transitions(bmdp.P_lo, bmdp.P_up, values, minimise=False)
    for p in (low, high):
        np.testing.assert_allclose(p.sum(axis=-1), 1.0)
        assert (p >= bmdp.P_lo - 1e-12).all() and (p <= bmdp.P_up + 1e-12).all()
    for _ in range(200):
        p = sample_inside(bmdp, rng).P
        assert (low @ values <= p @ values + 1e-12).all() and (p @ values <= high @ values + 1e-12).all()


def test_ivi_bounds_contain_every_sampled_mdp_and_are_attained(rng):
    base = random_mdp(rng, n_states=4, n_actions=2)
    bmdp = bounded_around(base, rng)
    policy = np.array([0, 1, 1, 0])
    result = interval_value_iteration(bmdp, policy=policy, tol=1e-11)
    assert result.converged
    for _ in range(300):
        values = policy_evaluation(sample_inside(bmdp, rng), policy)
        assert (result.lower <= values + 1e-8).all() and (values <= result.upper + 1e-8).all()
    rows = np.arange(4)
    for bound, minimise, rewards in ((result.lower, True, bmdp.R_lo), (result.upper, False, bmdp.R_up)):
        P = extremal_transitions(bmdp.P_lo, bmdp.P_up, bound, minimise=minimise)
        attained = policy_evaluation(FiniteMDP(P, rewards, bmdp.gamma), policy)
        np.testing.assert_allclose(attained, bound, atol=1e-8)
        assert rows.size  # the extremal MDP is a valid FiniteMDP (validated on construction)


def test_ivi_optimal_bounds_enclose_every_sampled_optimal_value(rng):
    bmdp = bounded_around(random_mdp(rng, n_states=4, n_actions=3), rng)
    pessimistic = interval_value_iteration(bmdp, order="pessimistic", tol=1e-11)
    optimistic = interval_value_iteration(bmdp, order="optimistic", tol=1e-11)
    for _ in range(300):
        optimal = value_iteration(sample_inside(bmdp, rng), tol=1e-10).values
        assert (pessimistic.lower <= optimal + 1e-7).all()
        assert (optimal <= optimistic.upper + 1e-7).all()


def test_orderings_pick_the_right_actions():
    """One state, two actions: a safe one [1, 1] and a risky one [0, 3] (wide reward interval)."""
    P = np.ones((1, 2, 1))
    bmdp = BoundedMDP(P, P, np.array([[1.0, 0.0]]), np.array([[1.0, 3.0]]), 0.5)
    assert interval_value_iteration(bmdp, order="pessimistic").policy[0] == 0
    assert interval_value_iteration(bmdp, order="optimistic").policy[0] == 1
    result = interval_value_iteration(bmdp, order="pessimistic")
    np.testing.assert_allclose([result.lower[0], result.upper[0]], [2.0, 2.0], atol=1e-6)  # 1/(1−0.5)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"P_lo": np.full((2, 1, 2), 0.7)}, r"Σ P_lo\[0, 0, :\] = 1.4 > 1"),
        ({"P_up": np.full((2, 1, 2), 0.4)}, "P_lo > P_up|< 1"),
        (
            {"P_lo": np.array([[[0.6, 0.0]], [[0.0, 0.0]]]), "P_up": np.array([[[0.5, 1.0]], [[1.0, 1.0]]])},
            "P_lo > P_up",
        ),
        ({"R_lo": np.ones((2, 1))}, "R_lo > R_up"),
    ],
)
def test_invalid_bounded_mdps_name_the_problem(change, match):
    args = {
        "P_lo": np.zeros((2, 1, 2)),
        "P_up": np.ones((2, 1, 2)),
        "R_lo": np.zeros((2, 1)),
        "R_up": np.zeros((2, 1)),
        "gamma": 0.9,
        **change,
    }
    with pytest.raises(ValueError, match=match):
        BoundedMDP(**args)


def test_ivi_runs_on_thousands_of_states(rng):
    """2000 states × 10 actions, 4 successors each (dense arrays): vectorised, so this takes seconds."""
    n, a = 2000, 10
    P_lo = np.zeros((n, a, n))
    P_up = np.zeros((n, a, n))
    successors = (np.arange(n)[:, None, None] + rng.integers(1, n // 4, size=(1, a, 1)) * np.arange(4)) % n
    index = np.arange(n)[:, None, None], np.arange(a)[None, :, None], successors
    P_lo[index], P_up[index] = 0.1, 0.5
    rewards = rng.normal(size=(n, a))
    bmdp = BoundedMDP(P_lo, P_up, rewards - 0.1, rewards + 0.1, 0.9)
    result = interval_value_iteration(bmdp, tol=1e-3, max_iterations=50)
    assert (result.lower <= result.upper + 1e-9).all()
    assert result.iterations == 50 or result.converged


def test_interval_q_values_are_the_backup_of_the_converged_bounds(rng):
    from lipsafe.tabular import interval_q_values

    bmdp = bounded_around(random_mdp(rng, n_states=4, n_actions=3), rng)
    result = interval_value_iteration(bmdp, order="pessimistic", tol=1e-12)
    q_lo, q_up = interval_q_values(bmdp, result.lower, result.upper)
    rows = np.arange(4)
    np.testing.assert_allclose(q_lo.max(axis=1), result.lower, atol=1e-9)
    np.testing.assert_allclose(q_up[rows, result.policy], result.upper, atol=1e-9)


def test_warm_start_and_point_bounds_reach_the_same_fixed_points(rng):
    bmdp = bounded_around(random_mdp(rng, n_states=5, n_actions=3), rng)
    cold = interval_value_iteration(bmdp, order="pessimistic", tol=1e-12)
    warm = interval_value_iteration(bmdp, order="pessimistic", tol=1e-12, initial=(cold.lower + 1, cold.upper - 1))
    np.testing.assert_allclose(warm.lower, cold.lower, atol=1e-9)
    np.testing.assert_allclose(warm.upper, cold.upper, atol=1e-9)
    started = interval_value_iteration(bmdp, order="pessimistic", tol=1e-12, initial=(cold.lower, cold.upper))
    assert started.iterations < cold.iterations / 10
    # Equal bounds take the plain value-iteration path: the exact MDP's optimal values.
    mdp = random_mdp(rng, n_states=5, n_actions=3)
    point = interval_value_iteration(BoundedMDP(mdp.P, mdp.P, mdp.R, mdp.R, mdp.gamma), tol=1e-12)
    exact = value_iteration(mdp, tol=1e-12)
    np.testing.assert_allclose(point.lower, exact.values, atol=1e-8)
    np.testing.assert_allclose(point.upper, exact.values, atol=1e-8)
