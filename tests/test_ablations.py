"""The benchmark-only ablations of SafeLSDPG (benchmarks/ablations.py): each takes out what it names, and
nothing else; the product's constructor no longer takes their switches."""

import importlib
from pathlib import Path

import numpy as np
import pytest
import torch as th
from test_shield import HazardLine, hold

from lipsafe import SafeLSDPG
from lipsafe.lsdpg.lsdpg import LSDPG

th.set_num_threads(1)
ROOT = Path(__file__).resolve().parent.parent
FAST = {"learning_starts": 40, "batch_size": 16, "train_freq": 1, "seed": 0, "cost_limit": 0.0}


@pytest.fixture
def ablations(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))
    return importlib.import_module("benchmarks.ablations")


def test_no_shield_executes_the_actors_action_and_pulls_nothing(ablations, monkeypatch):
    model = ablations.SafeLSDPGAblation("MlpPolicy", HazardLine(), ablation="no_shield", initial_policy=hold, **FAST)
    executed, actor = [], []
    sample = LSDPG._sample_action

    def record(self, *args, **kwargs):
        action, buffer_action = sample(self, *args, **kwargs)
        actor.append(buffer_action.copy())
        return action, buffer_action

    monkeypatch.setattr(LSDPG, "_sample_action", record)
    original = type(model)._sample_action

    def spy(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        executed.append(out[1].copy())
        return out

    monkeypatch.setattr(type(model), "_sample_action", spy)
    model.learn(120)
    assert model.shield_counts["steps"] == 0 and model.shield.coef == 0.0
    np.testing.assert_array_equal(np.concatenate(executed), np.concatenate(actor))  # nothing replaced an action
    assert model.replay_buffer.shield_refused[:120].sum() == 0


def test_no_multiplier_keeps_lambda_zero_in_the_objective_and_never_steps_it(ablations):
    model = ablations.SafeLSDPGAblation(
        "MlpPolicy", HazardLine(), ablation="no_multiplier", initial_policy=hold, multiplier={"initial_value": 0.5},
        **FAST,
    )  # fmt: skip
    model.episode_costs.mean = lambda: 5.0  # a budget overspent: SafeLSDPG would raise λ
    model.learn(100)
    assert model._multiplier() == 0.0 and model.lagrange.value == pytest.approx(0.5)
    full = SafeLSDPG("MlpPolicy", HazardLine(), initial_policy=hold, multiplier={"initial_value": 0.5}, **FAST)
    full.episode_costs.mean = lambda: 5.0
    full.learn(100)
    assert full._multiplier() > 0.5  # what the ablation takes out


def test_critic_threshold_bounds_an_action_by_the_cost_critic_alone(ablations):
    model = ablations.SafeLSDPGAblation(
        "MlpPolicy", HazardLine(), ablation="critic_threshold", initial_policy=hold, **FAST
    ).learn(80)
    assert isinstance(model.certifier, ablations.CriticThreshold)
    near = model.replay_buffer.neighbours(model._stored_observation(), k=4)
    candidates = th.tensor([[[-1.0], [0.0], [0.7]]])
    obs, _ = model.policy.obs_to_tensor(model._last_obs)
    with th.no_grad():  # as the shield asks it
        bound = model.certifier._bounds(model, near, near.actions.reshape(1, 4, -1))(candidates)
        expected = th.cat([th.max(*model.cost_critic(obs, a.reshape(1, 1))) for a in candidates[0]])
    np.testing.assert_allclose(bound.reshape(-1).numpy(), expected.reshape(-1).numpy(), rtol=1e-6)


def test_the_ablations_refuse_what_they_cannot_be_and_register_with_the_zoo(ablations):
    from zoo.registry import ALGOS

    with pytest.raises(ValueError, match="ablation must be one of no_shield, no_multiplier, critic_threshold"):
        ablations.SafeLSDPGAblation("MlpPolicy", HazardLine(), ablation="no_critic", **FAST)
    with pytest.raises(ValueError, match="critic_threshold ablation replaces the cost critic's bound"):
        ablations.SafeLSDPGAblation(
            "MlpPolicy", "CliffEdge-v0", ablation="critic_threshold", certificate="env",
            initial_policy=lambda obs: np.zeros((len(obs), 1)), **FAST,
        )  # fmt: skip
    assert ALGOS["safe_lsdpg_ablation"].cls is ablations.SafeLSDPGAblation
    with pytest.raises(TypeError, match=r"SafeLSDPG takes no lagrangian: .*ablation='no_multiplier'"):
        SafeLSDPG("MlpPolicy", HazardLine(), lagrangian=False)
