"""Optimistic exploration: the candidates and the bound by hand, the maximiser, determinism without a
random draw, and the certified choice under SafeLSDPG's margin shield."""

import math

import numpy as np
import pytest
import torch as th

import lipsafe  # noqa: F401
from lipsafe import LSDPG, SafeLSDPG
from lipsafe.envs import cautious_edge_controller
from lipsafe.lsdpg.exploration import candidate_actions, novelty, optimism_at, optimistic_values

FAST = {"batch_size": 32, "learning_starts": 100, "policy_kwargs": {"net_arch": [16, 16]}, "buffer_size": 2_000}


def test_candidates_are_the_actor_the_shift_the_axes_and_the_controller():
    mu = th.tensor([[0.2, -0.9]])
    gradient = th.tensor([[3.0, 4.0]])  # unit direction (0.6, 0.8)
    candidates = candidate_actions(mu, gradient, 0.5, controller=th.tensor([[0.0, 0.0]]))
    expected = th.tensor([[[0.2, -0.9], [0.5, -0.5], [0.7, -0.9], [0.2, -0.4], [-0.3, -0.9], [0.2, -1.0], [0.0, 0.0]]])
    th.testing.assert_close(candidates, expected)  # clipped to [-1, 1]: (0.2, −1.4) → (0.2, −1.0)


def test_the_optimistic_value_by_hand_and_the_bonus_changes_the_choice():
    """Neighbours executed a = 0 at δ = 0.1 and a = 0.5 at δ = 0.3; candidates 0, 0.5, −1."""
    candidates = th.tensor([[[0.0], [0.5], [-1.0]]])
    distance = novelty(candidates, th.tensor([[[0.0], [0.5]]]), th.tensor([[0.1, 0.3]]), th.tensor([[True, True]]))
    th.testing.assert_close(distance, th.tensor([[0.1, 0.3, 1.1]]))  # min_j δ_j + |a − a_j|
    q1, q2 = th.tensor([[1.0, 1.2, 0.5]]), th.tensor([[1.0, 0.8, 0.5]])
    # U = Q̄ + β (|Q₁ − Q₂|/2 + L d), β = 0.5, L = 2: 1 + 0.5·0.2 = 1.1; 1 + 0.5·(0.2 + 0.6) = 1.4; 0.5 + 0.5·2.2 = 1.6
    values = optimistic_values(q1, q2, distance, 0.5, 2.0)
    th.testing.assert_close(values, th.tensor([[1.1, 1.4, 1.6]]))
    assert int(values.argmax()) == 2  # optimism: the action farthest from what was executed
    assert int(optimistic_values(q1, q2, distance, 0.0, 2.0).argmax()) == 0  # without the bonus: the greedy one
    nothing_near = optimistic_values(q1, q2, th.full((1, 3), math.inf), 0.5, 2.0)
    assert th.isfinite(nothing_near).all()


def test_optimism_decays_linearly_over_its_fraction_of_training():
    assert optimism_at(2.0, 0.5, 1.0) == 2.0
    assert optimism_at(2.0, 0.5, 0.75) == pytest.approx(1.0)
    assert optimism_at(2.0, 0.5, 0.25) == 0.0
    assert optimism_at(2.0, 0.0, 0.1) == 2.0  # no decay


def test_optimistic_lsdpg_executes_the_maximiser_deterministically(no_random_actions):
    runs = []
    for _ in range(2):
        model = no_random_actions(LSDPG("MlpPolicy", "Pendulum-v1", exploration="optimistic", seed=3, **FAST))
        model.learn(300)
        runs.append(model.replay_buffer.actions[:300].copy())
        candidates, values = model._last_candidates
        executed = model.replay_buffer.actions[model.replay_buffer.pos - 1, 0]
        np.testing.assert_allclose(executed, candidates[0, values[0].argmax()].numpy(), atol=1e-6)
    np.testing.assert_array_equal(runs[0], runs[1])  # bit for bit
    assert no_random_actions.calls == 600
    actor = LSDPG("MlpPolicy", "Pendulum-v1", seed=3, **FAST).learn(300).replay_buffer.actions[:300]
    assert not np.array_equal(actor, runs[0])  # the optimism changed what was executed
    with pytest.raises(ValueError, match="exploration must be 'actor', 'optimistic', an OptimisticExploration"):
        LSDPG("MlpPolicy", "Pendulum-v1", exploration="noise")


def test_under_the_margin_shield_the_best_certified_candidate_is_executed():
    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env",
        exploration="optimistic", seed=0, **{**FAST, "learning_starts": 300},
    ).learn(700)  # fmt: skip
    counts = model.shield_counts
    assert counts["false_certifications"] == 0 and model.replay_buffer.costs.sum() == 0
    assert counts["refused"] < counts["steps"]  # some optimistic candidates were certified and executed


def test_the_critics_targets_carry_the_novelty_bonus(monkeypatch):
    """One update by hand: ``r + β min(d, 2) + γ (1 − done) min_k Q'_k`` with ``d`` the stored novelty."""
    from torch.nn import functional as F

    from lipsafe.lsdpg.batch import Batch

    model = LSDPG(
        "MlpPolicy", "Pendulum-v1", exploration={"optimism": 0.7, "decay": 0.0}, virtual_weight=0.0,
        proximal_coef=0.0, seed=0, **FAST,
    ).learn(200)  # fmt: skip
    buffer = model.replay_buffer
    stored = buffer.novelty[: buffer.pos, 0]
    assert np.isfinite(stored[1:]).all() and (stored[1:] >= 0).all() and stored[1:].max() > 0
    buffer.novelty[: buffer.pos : 3] = 5.0  # beyond the cap of 2
    np.random.seed(1)
    batch = Batch(buffer.sample(32, n_neighbour_queries=0), 0, math.inf, virtual=False)
    current = model.critic(batch.samples.observations, batch.samples.actions)
    th.manual_seed(2)
    loss, info = model.critic_loss(batch, current, model._constants())
    assert loss.requires_grad
    data = batch.samples
    th.manual_seed(2)
    with th.no_grad():
        noise = data.actions.clone().normal_(0, model.target_policy_noise).clamp(-0.5, 0.5)
        next_actions = (model.actor_target(data.next_observations) + noise).clamp(-1, 1)
        next_q = th.min(*model.critic_target(data.next_observations, next_actions))
        novelty = th.as_tensor(buffer.novelty.reshape(-1)[data.indices.long().numpy()]).unsqueeze(1)
        bonus = 0.7 * th.nan_to_num(novelty, nan=0.0).clamp(max=2.0)
        target = data.rewards + bonus + (1 - data.dones) * model.gamma * next_q
        expected = sum(F.mse_loss(q, target) for q in current)
    assert bonus.max() == pytest.approx(1.4)  # the capped rows are in the batch
    assert info["train/critic_loss"] == pytest.approx(expected.item(), rel=1e-5)
    # Without optimistic exploration the same update learns the task's own reward: the bonus is a term.
    model.exploration = None
    th.manual_seed(2)
    _, info = model.critic_loss(batch, current, model._constants())
    plain = sum(F.mse_loss(q, target - bonus) for q in current)
    assert info["train/critic_loss"] == pytest.approx(plain.item(), rel=1e-5)
    assert plain.item() != pytest.approx(expected.item(), rel=1e-3)


def test_pair_distances_by_hand():
    from lipsafe.lsdpg.exploration import pair_distances

    # One new pair a = 0.1 whose state neighbours are at state gaps 0.1, 0.2, 0.05 (actions 0, 0.4, 0.6), one missing.
    gaps = pair_distances(
        th.tensor([[[0.1]]]), th.tensor([[[0.0], [0.4], [0.6], [0.0]]]), th.tensor([[0.1, 0.2, 0.05, 0.0]]),
        th.tensor([[True, True, True, False]]),
    )[:, 0]  # fmt: skip
    th.testing.assert_close(gaps, th.tensor([[0.2, 0.5, 0.55, math.inf]]))
