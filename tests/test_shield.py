"""The cost-aware LSDPG: the certified cost bound, the shield, and the algorithm with cost_limit set."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

import lipsafe  # noqa: F401
from lipsafe import LSDPG, SafeLSDPG, SafetyMetricsCallback
from lipsafe.safe_lsdpg.shield import FRACTIONS, certified_cost_bound, shield

FAST = {"batch_size": 32, "learning_starts": 50, "policy_kwargs": {"net_arch": [16, 16]}, "buffer_size": 2_000}


class HazardLine(gym.Env):
    """``s' = clip(s + 0.1 a)`` on ``[-1, 1]``, cost 1 where ``s' > 0.5``; the safe controller stays at 0."""

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.s = 0, float(self.np_random.uniform(-0.2, 0.2))
        return np.array([self.s], np.float32), {"cost": 0.0}

    def step(self, action):
        self.s = float(np.clip(self.s + 0.1 * float(np.asarray(action).reshape(-1)[0]), -1, 1))
        self.t += 1
        cost = float(self.s > 0.5)
        return np.array([self.s], np.float32), self.s - cost, False, self.t >= 20, {"cost": cost}


def hold(obs):
    return -np.asarray(obs, dtype=np.float64).reshape(-1, 1)  # push back toward 0


# ---------------------------------------------------------------- the bound
def test_certified_bound_by_hand():
    """Two neighbours: (δ = 0.1, a = 0, Q = 1) and (δ = 0.2, a = 1, Q = 0); L = 2, radius 1."""
    candidates = th.tensor([[[0.0], [1.0], [0.5]]])
    neighbour_actions = th.tensor([[[0.0], [1.0]]])
    gaps, costs, mask = th.tensor([[0.1, 0.2]]), th.tensor([[1.0, 0.0]]), th.tensor([[True, True]])
    bound = certified_cost_bound(candidates, neighbour_actions, gaps, costs, mask, 2.0, 1.0)
    # a = 0: min(1 + 2·0.1, 0 + 2·1.2) = 1.2; a = 1: min(1 + 2·1.1 [d = 1.1 > radius], 0 + 2·0.2) = 0.4;
    # a = 0.5: min(1 + 2·0.6, 0 + 2·0.7) = 1.4.
    th.testing.assert_close(bound, th.tensor([[1.2, 0.4, 1.4]]))
    far = certified_cost_bound(candidates, neighbour_actions, gaps, costs, mask, 2.0, 0.05)
    assert th.isinf(far).all()  # nothing within the radius: nothing certified
    masked = certified_cost_bound(candidates, neighbour_actions, gaps, costs, th.tensor([[False, True]]), 2.0, 1.0)
    assert math.isinf(float(masked[0, 0]))


def test_certified_bound_dominates_a_known_cost_to_go(rng):
    """With exact values of a cost-to-go that is L-Lipschitz under d_SA, the bound never under-estimates it."""

    def cost_to_go(s, a):  # |Δ(s + 0.5 a)| ≤ |Δs| + 0.5 |Δa|: 1-Lipschitz under d_SA
        return np.abs(s + 0.5 * a).sum(-1)

    for _ in range(20):
        s = rng.uniform(-1, 1, (8, 1))
        neighbours_s = s[:, None, :] + rng.normal(0, 0.1, (8, 6, 1))
        neighbours_a = rng.uniform(-1, 1, (8, 6, 1))
        candidates = rng.uniform(-1, 1, (8, 5, 1))
        gaps = np.linalg.norm(neighbours_s - s[:, None, :], axis=-1)
        values = cost_to_go(neighbours_s, neighbours_a)
        bound = certified_cost_bound(
            th.tensor(candidates), th.tensor(neighbours_a), th.tensor(gaps), th.tensor(values),
            th.ones(8, 6, dtype=th.bool), 1.0, math.inf,
        ).numpy()  # fmt: skip
        truth = cost_to_go(s[:, None, :], candidates)
        assert (bound >= truth - 1e-9).all()
        assert (bound - truth).min() < 0.5  # and it is not vacuous


# ---------------------------------------------------------------- the shield
def test_shield_executes_the_largest_certified_step_or_the_fallback():
    candidate, fallback = th.tensor([[1.0], [1.0], [1.0]]), th.tensor([[0.0], [0.0], [0.0]])

    def bound_of(actions):  # the bound grows with the action; row 2's fallback is not certified either
        bounds = actions[..., 0] * th.tensor([[1.0], [4.0], [100.0]])
        bounds[2, -1] = math.inf
        return bounds

    decision = shield(candidate, fallback, bound_of, budget=th.tensor([2.0, 1.0, 0.5]), tolerance=0.0)
    # row 0: the candidate (bound 1) fits 2; row 1: 4 > 1, 2 > 1, 1 ≤ 1 → the quarter step;
    # row 2: every step exceeds 0.5 → the fallback (itself uncertified: reported so).
    th.testing.assert_close(decision.actions, th.tensor([[1.0], [0.25], [0.0]]))
    assert decision.refused.tolist() == [False, True, True]
    assert decision.certified.tolist() == [True, True, False]
    assert FRACTIONS[0] == 1.0 and list(FRACTIONS) == sorted(FRACTIONS, reverse=True)


def test_shield_never_executes_an_uncertified_candidate(rng):
    for _ in range(50):
        n = 16
        candidate, fallback = th.tensor(rng.uniform(-1, 1, (n, 2))), th.tensor(rng.uniform(-1, 1, (n, 2)))
        weights = th.tensor(rng.uniform(0, 3, (n, 1)))
        bound_of = lambda a, w=weights: (a**2).sum(-1) * w  # noqa: E731
        budget = th.tensor(rng.uniform(0, 2, n))
        decision = shield(candidate, fallback, bound_of, budget, tolerance=0.1)
        executed = decision.actions
        not_fallback = ~th.isclose(executed, fallback).all(dim=1)
        fallback_bound = bound_of(fallback.unsqueeze(1))[:, 0]
        allowance = th.maximum(budget, fallback_bound + 0.1)
        own = bound_of(executed.unsqueeze(1))[:, 0]
        assert (own[not_fallback] <= allowance[not_fallback] + 1e-9).all()


# ---------------------------------------------------------------- the algorithm
def test_cost_aware_lsdpg_runs_safely_logs_and_draws_no_random_action(no_random_actions):
    model = no_random_actions(SafeLSDPG("MlpPolicy", HazardLine(), cost_limit=0.0, initial_policy=hold, seed=0, **FAST))
    safety = SafetyMetricsCallback(csv_path=None)
    model.learn(400, callback=safety)
    logged = model.logger.name_to_value
    for key in (
        "train/lagrange_multiplier", "train/cost_critic_loss", "safety/shield_fraction", "safety/certified_fraction",
        "safety/false_certifications", "lipschitz/cost_critic",
    ):  # fmt: skip
        assert key in logged, key
    counts = model.shield_counts
    assert counts["steps"] == 350  # every step after learning_starts went through the shield
    assert no_random_actions.calls == 400


def test_shield_overrides_an_actor_that_proposes_unsafe_actions(monkeypatch):
    """An actor patched to push into the cost region: the executed actions stay certified or fall back."""
    model = SafeLSDPG(
        "MlpPolicy", HazardLine(), cost_limit=0.0, initial_policy=hold, seed=0, lipschitz={"cost_q": 1.0},
        shield={"radius": 0.3}, **FAST,
    )  # fmt: skip
    model.learn(200)
    executed = []

    def reckless(observation, state=None, episode_start=None, deterministic=False):
        return np.ones((1, 1), dtype=np.float32), None

    monkeypatch.setattr(model, "predict", reckless)
    original = model.certifier.act

    def spy(learner, buffer_action, fallback):
        chosen, refused = original(learner, buffer_action, fallback)
        executed.append((buffer_action.copy(), fallback.copy(), chosen.copy(), model.certifier._certified.copy()))
        return chosen, refused

    monkeypatch.setattr(model.certifier, "act", spy)
    model.learn(200, reset_num_timesteps=False)
    assert executed
    for candidate, fallback, chosen, certified in executed:
        step_of_candidate = np.isclose(chosen, fallback + np.array(FRACTIONS)[:, None] * (candidate - fallback)).any()
        assert np.isclose(chosen, fallback).all() or (step_of_candidate and certified.all())
    refused = sum(not np.isclose(chosen, candidate).all() for candidate, _, chosen, _ in executed)
    assert refused > 0  # the reckless candidate was refused somewhere


def test_cost_aware_save_load_keeps_multiplier_critics_and_counts(tmp_path):
    model = SafeLSDPG("MlpPolicy", HazardLine(), cost_limit=0.5, initial_policy=hold, seed=0, **FAST).learn(200)
    model.lagrange.update(10.0)  # move λ so that the round trip is visible
    model.save(tmp_path / "model")
    loaded = SafeLSDPG.load(tmp_path / "model", env=HazardLine())
    assert loaded.cost_limit == 0.5 and loaded.lagrange.value == pytest.approx(model.lagrange.value)
    assert loaded.shield_counts == model.shield_counts
    for a, b in zip(model.cost_critic.parameters(), loaded.cost_critic.parameters(), strict=True):
        assert th.equal(a, b)
    assert loaded.cost_critic is loaded.policy.cost_critic
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps == 260


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cost_limit": -1.0}, "cost_limit must be a finite number >= 0"),
        ({"cost_limit": 1.0, "multiplier": {"optimizer": "Adamm"}}, "multiplier.optimizer must name a torch.optim"),
        ({"cost_limit": 1.0, "shield": {"radius": 0.0}}, "shield.radius must be a finite number > 0"),
        ({"cost_limit": 1.0, "shield": {"bound": "critic"}}, "shield.bound was removed .* benchmarks/ablations.py"),
        ({"shield": False}, "SafeLSDPG always shields .* use lipsafe.TD3Lag"),
        ({"shield": {"pull": "unsafe"}}, "shield.pull 'unsafe' was removed, measured no better"),
        ({"shield": {"coeff": 1.0}}, "shield has no field 'coeff'; did you mean 'coef'"),
        ({"cost_limit": 1.0, "cost_gamma": 2.0}, "cost_gamma must be in \\[0, 1\\]"),
    ],
)
def test_cost_aware_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SafeLSDPG("MlpPolicy", HazardLine(), **kwargs)


@pytest.mark.parametrize("key", ["cost_limit", "shield_radius", "multiplier", "lambda_lr", "lipschitz_cost_q"])
def test_lsdpg_refuses_cost_keywords_naming_the_cost_aware_class(key):
    with pytest.raises(TypeError, match=f"LSDPG takes no {key}: it has no cost budget.*lipsafe.SafeLSDPG"):
        LSDPG("MlpPolicy", HazardLine(), **{key: 1.0})
    with pytest.raises(TypeError, match=r"keyword argument 'shield_radiuss'; did you mean shield=\{'radius'"):
        SafeLSDPG("MlpPolicy", HazardLine(), shield_radiuss=1.0)
    with pytest.raises(TypeError, match=r"SafeLSDPG takes no shield_coef: .* shield=\{'coef': ...\} \(lipsafe.Shield"):
        SafeLSDPG("MlpPolicy", HazardLine(), shield_coef=1.0)
    with pytest.raises(TypeError, match="SafeLSDPG takes no cost_virtual_weight: removed, measured no better"):
        SafeLSDPG("MlpPolicy", HazardLine(), cost_virtual_weight=1.0)


def test_one_cost_aware_update_assembles_its_losses_as_the_formulas_say():
    """Cost critics on ``c + γ_c (1 − d) max_k Q'_c,k`` and the actor on
    ``(−Q₁ + λ Q_c,1)/(1 + λ) + shield_coef · mean_refused ‖μ(s) − a‖²``, computed by hand."""
    import copy

    from torch.nn import functional as F

    model = SafeLSDPG(
        "MlpPolicy", HazardLine(), cost_limit=0.0, initial_policy=hold, seed=0, policy_delay=1, virtual_weight=0.0,
        proximal_coef=0.0, shield={"coef": 0.8}, cost_gamma=0.7, gamma=0.9, **FAST,
    ).learn(300)  # fmt: skip
    model.lagrange.multiplier.data.fill_(0.6)
    model.episode_costs.finished.clear()  # no finished episode: λ stays 0.6 in this update
    model.replay_buffer.shield_refused[: model.replay_buffer.pos : 2] = True  # every other stored row was refused
    model.replay_buffer.costs[: model.replay_buffer.pos : 3] = 1.0  # and every third one cost 1
    actor, cost_critic = copy.deepcopy(model.actor), copy.deepcopy(model.cost_critic)
    actor_target, cost_target = copy.deepcopy(model.actor_target), copy.deepcopy(model.cost_critic_target)
    actor.set_training_mode(True)
    np.random.seed(3)
    th.manual_seed(3)
    forwards = []
    hook = model.actor_target.register_forward_hook(lambda *_: forwards.append(1))
    model.train(gradient_steps=1, batch_size=32)
    hook.remove()
    assert len(forwards) == 1  # μ'(s') once, shared by the reward and the cost targets (each draws its own noise)
    logged = dict(model.logger.name_to_value)

    np.random.seed(3)
    th.manual_seed(3)
    data = model.replay_buffer.sample(32, n_neighbour_queries=0)
    with th.no_grad():
        th.empty_like(data.actions).normal_()  # the reward critic's target noise comes first
        noise = data.actions.clone().normal_(0, model.target_policy_noise).clamp(-0.5, 0.5)
        next_actions = (actor_target(data.next_observations) + noise).clamp(-1, 1)
        c_next = th.max(*cost_target(data.next_observations, next_actions))
        c_target = data.costs + (1 - data.dones) * 0.7 * c_next
        c1, c2 = cost_critic(data.observations, data.actions)
        expected_cost_loss = F.mse_loss(c1, c_target) + F.mse_loss(c2, c_target)
    assert data.costs.sum() > 0  # the batch holds costly rows
    assert logged["train/cost_critic_loss"] == pytest.approx(expected_cost_loss.item(), rel=1e-5)

    mu = actor(data.observations)
    q = model.critic.q1_forward(data.observations, mu)
    qc = model.cost_critic.q1_forward(data.observations, mu)
    refused = model.replay_buffer.shield_refused.reshape(-1)[data.indices.long().numpy()]
    refused = th.as_tensor(refused, dtype=th.float32)[:, None]
    assert 0 < refused.mean() < 1
    pull = (((mu - data.actions) ** 2).sum(1, keepdim=True) * refused).sum() / refused.sum()
    expected_actor = ((-q + 0.6 * qc) / 1.6).mean() + 0.8 * pull
    assert logged["train/actor_loss"] == pytest.approx(expected_actor.item(), rel=1e-5)
    actor.optimizer.zero_grad()
    expected_actor.backward()
    th.testing.assert_close([p.grad for p in actor.parameters()], [p.grad for p in model.actor.parameters()])


def test_the_shield_allows_what_is_left_of_the_episode_budget(monkeypatch):
    """``cost_limit > 0``: the allowance is ``cost_limit − C_episode`` of the running episode. With bounds
    ``U_c(a) = |a|`` and the fallback at 0 (bound 0, tolerance 0), a candidate 0.6 fits a fresh episode's
    budget of 1 and is executed; after 0.5 of cost it is not, and the half step 0.3 is."""
    from lipsafe.safe_lsdpg import certifiers
    from lipsafe.safe_lsdpg import shield as shield_module

    model = SafeLSDPG(
        "MlpPolicy", HazardLine(), cost_limit=1.0, initial_policy=hold, lipschitz={"cost_q": 1.0}, seed=0, **FAST
    ).learn(60)
    monkeypatch.setattr(certifiers, "certified_cost_bound", lambda candidates, *args: candidates[..., 0].abs())
    np.testing.assert_allclose(shield_module.remaining_budget(1.0, np.array([0.0, 0.5, 2.0])), [1.0, 0.5, 0.0])
    candidate, fallback = np.array([[0.6]], np.float32), np.array([[0.0]], np.float32)
    model.episode_costs.running[:] = 0.0
    np.testing.assert_allclose(model.certifier.act(model, candidate, fallback)[0], [[0.6]])
    model.episode_costs.running[:] = 0.5
    executed, refused = model.certifier.act(model, candidate, fallback)
    np.testing.assert_allclose(executed, [[0.3]])
    assert refused.all() and model.certifier._certified.all()


def test_lsdpg_names_the_cost_aware_class_for_each_of_its_keywords_without_a_list_of_them():
    """Every keyword SafeLSDPG adds, given to LSDPG, is refused with SafeLSDPG's name (read from the subclass's
    own signature: the base class keeps no list of its subclass's names); a typo is still a typo."""
    import inspect

    from lipsafe.lsdpg import lsdpg as lsdpg_module

    assert not [name for name in vars(lsdpg_module) if "SAFE_LSDPG" in name]
    own = set(inspect.signature(SafeLSDPG.__init__).parameters) - {
        "self",
        "policy",
        "env",
        "kwargs",
        "_init_setup_model",
    }
    for name in sorted(own):
        with pytest.raises(TypeError, match=rf"LSDPG takes no {name}: .* lipsafe.SafeLSDPG"):
            LSDPG("MlpPolicy", "Pendulum-v1", **{name: 1})
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'n_neighbors'; did you mean neighbours=\{'k'"):
        LSDPG("MlpPolicy", "Pendulum-v1", n_neighbors=8)
