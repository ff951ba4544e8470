import itertools

import numpy as np
import pytest
import torch as th
from scipy import stats

from lipsafe.lipschitz import (
    interval_argmax,
    kantorovich,
    neighbour_interval,
    optimistic_leq,
    pessimistic_leq,
    q_lipschitz,
    sa_distance,
    state_distribution_lipschitz,
    v_lipschitz,
)


def test_value_constants_hand_computed():
    # γ L_P (1 + L_π) = 0.9 · 0.5 · 2 = 0.9  →  L_Q = 2 / 0.1 = 20, L_V = 40, L_δ = 0.9·0.5·1/0.1 = 4.5
    assert q_lipschitz(2.0, 0.5, 1.0, 0.9) == pytest.approx(20.0)
    assert v_lipschitz(2.0, 0.5, 1.0, 0.9) == pytest.approx(40.0)
    assert state_distribution_lipschitz(0.5, 1.0, 0.9) == pytest.approx(4.5)
    # Finite horizon: L_R Σ_{k<3} 0.9^k = 2 (1 + 0.9 + 0.81)
    assert q_lipschitz(2.0, 0.5, 1.0, 0.9, horizon=3) == pytest.approx(2 * 2.71)
    assert q_lipschitz(2.0, 0.5, 1.0, 0.9, horizon=1) == pytest.approx(2.0)
    assert v_lipschitz(2.0, 0.5, 1.0, 0.9, horizon=3) == pytest.approx(4 * 2.71)
    assert state_distribution_lipschitz(0.5, 1.0, 0.9, horizon=2) == pytest.approx(0.45 * 1.9)
    # The finite form converges to the infinite one.
    assert q_lipschitz(2.0, 0.5, 1.0, 0.9, horizon=2000) == pytest.approx(20.0)


def test_finite_horizon_when_infinite_form_refused():
    # Double integrator: ‖A‖ ≈ 1.618, so γ L_P (1 + L_π) > 1 for any policy.
    with pytest.raises(ValueError, match=r"needs γ L_P \(1 \+ L_π\) < 1, got 2.257.*pass horizon=H"):
        q_lipschitz(1.0, 1.618, 0.5, 0.93)
    with pytest.raises(ValueError, match="needs γ L_P"):
        v_lipschitz(1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="state-distribution"):
        state_distribution_lipschitz(1.0, 1.0, 0.99)
    ratio = 0.93 * 1.618 * 1.5
    assert q_lipschitz(1.0, 1.618, 0.5, 0.93, horizon=4) == pytest.approx(sum(ratio**k for k in range(4)))
    assert q_lipschitz(1.0, 1.0, 0.0, 1.0, horizon=7) == pytest.approx(7.0)  # ratio exactly 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"reward_lipschitz": -1.0}, "reward_lipschitz must be a finite number >= 0, got -1.0"),
        ({"transition_lipschitz": float("nan")}, "transition_lipschitz must be a finite number"),
        ({"policy_lipschitz": -0.1}, "policy_lipschitz must be"),
        ({"gamma": 1.5}, r"gamma must be in \[0, 1\], got 1.5"),
        ({"horizon": 0}, "horizon must be an integer >= 1 or None, got 0"),
        ({"horizon": 2.5}, "horizon must be an integer"),
    ],
)
def test_constant_bad_input(kwargs, message):
    args = {"reward_lipschitz": 1.0, "transition_lipschitz": 0.5, "policy_lipschitz": 0.5, "gamma": 0.9}
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        q_lipschitz(**args)


def test_constant_wrong_type():
    with pytest.raises(TypeError, match="reward_lipschitz must be a real number, got str"):
        q_lipschitz("1", 0.5, 0.5, 0.9)


def test_neighbour_interval_equals_brute_force(rng):
    values = rng.normal(size=(50, 7))
    distances = rng.uniform(0, 2, size=(50, 7))
    errors = rng.uniform(0, 0.3, size=(50, 7))
    lower, upper, crossed = neighbour_interval(th.tensor(values), th.tensor(distances), 1.5, th.tensor(errors))
    for row in range(50):
        lo = max(values[row, i] - errors[row, i] - 1.5 * distances[row, i] for i in range(7))
        up = min(values[row, i] + errors[row, i] + 1.5 * distances[row, i] for i in range(7))
        assert lower[row].item() == pytest.approx(lo)
        assert upper[row].item() == pytest.approx(up)
        assert crossed[row].item() == (lo > up)
    assert crossed.any() and not crossed.all()  # this data contradicts L = 1.5 in some rows


def test_neighbour_interval_contains_a_lipschitz_function(rng):
    # Q(x) = L‖x‖-ish function sampled at neighbours: the interval at the query must contain Q(query).
    lipschitz = 2.0
    points = rng.uniform(-1, 1, size=(30, 3))
    query = rng.uniform(-1, 1, size=3)
    q = lambda x: lipschitz * np.abs(x - 0.2).sum(axis=-1) / np.sqrt(3)  # noqa: E731 - ‖·‖₁/√3 ≤ ‖·‖₂
    distances = np.linalg.norm(points - query, axis=1)
    lower, upper, crossed = neighbour_interval(th.tensor(q(points)), th.tensor(distances), lipschitz)
    assert lower.item() <= q(query) <= upper.item()
    assert not crossed.item()


def test_neighbour_interval_mask_and_empty_rows():
    values = th.tensor([[1.0, 5.0], [2.0, 3.0]])
    distances = th.tensor([[0.0, 0.0], [1.0, 1.0]])
    mask = th.tensor([[True, False], [False, False]])
    lower, upper, crossed = neighbour_interval(values, distances, 1.0, mask=mask)
    assert lower.tolist() == [1.0, float("-inf")]
    assert upper.tolist() == [1.0, float("inf")]
    assert crossed.tolist() == [False, False]
    # Unmasked, the first row is crossed: two exact estimates 1 and 5 at distance 0 contradict any L.
    _, _, crossed = neighbour_interval(values, distances, 1.0)
    assert crossed.tolist() == [True, False]


def test_neighbour_interval_bad_input():
    with pytest.raises(ValueError, match=r"distances must have the shape of values \(2, 3\), got \(2, 2\)"):
        neighbour_interval(th.zeros(2, 3), th.zeros(2, 2), 1.0)
    with pytest.raises(ValueError, match="distances must be >= 0"):
        neighbour_interval(th.zeros(2), th.tensor([-1.0, 0.0]), 1.0)
    with pytest.raises(ValueError, match="lipschitz must be a finite number >= 0, got -2"):
        neighbour_interval(th.zeros(2), th.zeros(2), -2.0)
    with pytest.raises(ValueError, match="errors must be >= 0"):
        neighbour_interval(th.zeros(2), th.zeros(2), 1.0, errors=-0.1)
    with pytest.raises(ValueError, match="do not broadcast"):
        neighbour_interval(th.zeros(2, 3), th.zeros(2, 3), 1.0, errors=th.zeros(4))
    with pytest.raises(TypeError, match="real floating tensor, got dtype torch.bool"):
        neighbour_interval(th.zeros(2, dtype=th.bool), th.zeros(2), 1.0)
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        neighbour_interval(th.zeros(2), th.zeros(2), 1.0, mask=th.ones(2))


def test_sa_distance_is_taxicab_of_euclidean_norms():
    d = sa_distance(th.tensor([0.0, 0.0]), th.tensor([0.0]), th.tensor([3.0, 4.0]), th.tensor([-2.0]))
    assert d.item() == pytest.approx(7.0)


def test_orderings_on_a_constructed_case():
    # Candidates: a safe narrow interval, a risky wide one with the highest upper bound, and ties.
    lower = th.tensor([[1.0, -5.0, 1.0, 0.0]])
    upper = th.tensor([[2.0, 10.0, 3.0, 10.0]])
    assert interval_argmax(lower, upper, "pessimistic").item() == 2  # max lower 1.0, tie → larger upper
    assert interval_argmax(lower, upper, "optimistic").item() == 3  # max upper 10, tie → larger lower
    # Batched, along dim 0.
    assert interval_argmax(lower.T, upper.T, "pessimistic", dim=0).tolist() == [2]
    # Infinite bounds (no neighbour) still pick a tied candidate.
    assert interval_argmax(th.tensor([0.0, -np.inf]), th.tensor([1.0, np.inf]), "optimistic").item() == 1
    with pytest.raises(ValueError, match="order must be 'pessimistic' or 'optimistic', got 'greedy'"):
        interval_argmax(lower, upper, "greedy")


def test_argmax_agrees_with_pairwise_orderings(rng):
    lower = th.tensor(rng.integers(0, 3, size=(200, 4)).astype(float))
    upper = lower + th.tensor(rng.integers(0, 3, size=(200, 4)).astype(float))
    for order, leq in (("pessimistic", pessimistic_leq), ("optimistic", optimistic_leq)):
        best = interval_argmax(lower, upper, order)
        for row in range(200):
            b = best[row]
            for j in range(4):
                assert leq(lower[row, j], upper[row, j], lower[row, b], upper[row, b])


def test_kantorovich_one_dimensional(rng):
    a, b = rng.normal(size=500), rng.normal(loc=0.7, size=400)
    assert kantorovich(a, b) == pytest.approx(stats.wasserstein_distance(a, b))
    assert kantorovich(np.array([0.0]), np.array([3.0])) == pytest.approx(3.0)
    # A pure shift by c has distance c.
    assert kantorovich(a, a + 0.25) == pytest.approx(0.25)


def test_kantorovich_discrete_linear_program():
    points = np.array([0.0, 1.0, 3.0])
    distances = np.abs(points[:, None] - points[None, :])
    p = np.array([0.5, 0.5, 0.0])
    q = np.array([0.0, 0.5, 0.5])
    # On the line the LP equals the 1-D closed form: move 0.5 from 0→1 and 0.5 from 1→3 ... = 0.5·1 + 0.5·2
    assert kantorovich(p, q, distances=distances) == pytest.approx(1.5)
    assert kantorovich(p, q, distances=distances) == pytest.approx(stats.wasserstein_distance(points, points, p, q))
    # A 2-D metric: brute force over the vertices of the transport polytope for 2×2 plans.
    xy = np.array([[0, 0], [1, 0]])
    uv = np.array([[0, 1], [1, 1]])
    cost = np.linalg.norm(xy[:, None] - uv[None], axis=-1)
    p, q = np.array([0.3, 0.7]), np.array([0.6, 0.4])
    best = min(
        sum(plan[i][j] * cost[i, j] for i, j in itertools.product(range(2), range(2)))
        for t in np.linspace(0, 0.3, 3001)
        for plan in [[[t, 0.3 - t], [0.6 - t, 0.4 - 0.3 + t]]]
        if min(t, 0.3 - t, 0.6 - t, 0.1 + t) >= 0
    )
    assert kantorovich(p, q, distances=cost) == pytest.approx(best, abs=1e-6)


def test_kantorovich_bad_input():
    with pytest.raises(ValueError, match="non-empty 1-D arrays"):
        kantorovich(np.array([]), np.array([1.0]))
    with pytest.raises(ValueError, match=r"distances must have shape \(len\(p\), len\(q\)\) = \(2, 2\)"):
        kantorovich(np.array([0.5, 0.5]), np.array([0.5, 0.5]), distances=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="p must be a probability vector"):
        kantorovich(np.array([0.5, 0.6]), np.array([0.5, 0.5]), distances=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="distances must be finite and >= 0"):
        kantorovich(np.array([0.5, 0.5]), np.array([0.5, 0.5]), distances=-np.ones((2, 2)))
