"""Batched critics (lipsafe.common.ensemble), fused optimizers and foreach target updates (issue 23): the same
maths as stable-baselines3's separate critics, loop optimizer and polyak loop."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.utils import polyak_update as sb3_polyak_update
from torch import nn

from lipsafe import LSDPG, SafeLSDPG
from lipsafe.common.ensemble import EnsembleCritic, EnsembleLinear
from lipsafe.nn import frozen, polyak_update

th.set_num_threads(1)
OBS = gym.spaces.Box(-1, 1, (5,), np.float32)
ACT = gym.spaces.Box(-1, 1, (2,), np.float32)
SMALL = {"net_arch": [32, 32]}


def critic_pair(seed: int = 0) -> tuple[ContinuousCritic, EnsembleCritic]:
    kwargs = {"net_arch": [16, 16], "features_dim": 5, "activation_fn": nn.ReLU, "n_critics": 2}
    th.manual_seed(seed)
    separate = ContinuousCritic(OBS, ACT, features_extractor=FlattenExtractor(OBS), **kwargs)
    th.manual_seed(seed)
    batched = EnsembleCritic(OBS, ACT, features_extractor=FlattenExtractor(OBS), **kwargs)
    return separate, batched


def members(critic: EnsembleCritic, layer: int, name: str) -> list[th.Tensor]:
    return list(getattr(critic.q_ensemble.layers[layer], name).unbind(0))


def test_batched_critic_starts_from_the_separate_critics_weights_and_computes_the_same_values_and_gradients():
    separate, batched = critic_pair()
    for layer in (0, 2, 4):  # same seed: exactly SB3's initial weights, stacked
        for name in ("weight", "bias"):
            for k in range(2):
                assert th.equal(members(batched, layer, name)[k], getattr(separate.q_networks[k][layer], name))
    obs, actions = th.randn(64, 5), th.randn(64, 2).clamp(-1, 1)
    q_sep, q_bat = separate(obs, actions), batched(obs, actions)
    assert len(q_bat) == 2 and q_bat[0].shape == (64, 1)
    for a, b in zip(q_sep, q_bat, strict=True):
        th.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)  # a batched matmul may round differently
    weights = th.arange(1.0, 3.0)  # the members weighted differently: a swapped member would show
    sum(w * q.pow(2).mean() for w, q in zip(weights, q_sep, strict=True)).backward()
    sum(w * q.pow(2).mean() for w, q in zip(weights, q_bat, strict=True)).backward()
    for layer in (0, 2, 4):
        for name in ("weight", "bias"):
            for k in range(2):
                expected = getattr(separate.q_networks[k][layer], name).grad
                th.testing.assert_close(getattr(batched.q_ensemble.layers[layer], name).grad[k], expected)


def test_q1_forward_is_the_first_member_and_reaches_its_actions_only_through_it():
    separate, batched = critic_pair(1)
    obs = th.randn(8, 5)
    a_sep, a_bat = th.randn(8, 2, requires_grad=True), th.randn(8, 2)
    a_bat = a_sep.detach().clone().requires_grad_()
    th.testing.assert_close(batched.q1_forward(obs, a_bat), separate.q1_forward(obs, a_sep))
    batched.q1_forward(obs, a_bat).sum().backward()
    separate.q1_forward(obs, a_sep).sum().backward()
    th.testing.assert_close(a_bat.grad, a_sep.grad)
    first_layer = batched.q_ensemble.layers[0].weight.grad
    assert first_layer[0].abs().sum() > 0 and th.equal(first_layer[1], th.zeros_like(first_layer[1]))


def test_ensemble_linear_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match=r"EnsembleLinear needs weight \(n, out, in\)"):
        EnsembleLinear(th.zeros(2, 3, 4), th.zeros(2, 4))


def test_separate_state_dict_loads_into_the_batched_critic():
    separate, _ = critic_pair(2)
    _, batched = critic_pair(3)  # other weights
    batched.load_state_dict(separate.state_dict())
    obs, actions = th.randn(4, 5), th.randn(4, 2)
    for a, b in zip(separate(obs, actions), batched(obs, actions), strict=True):
        th.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)


def test_polyak_update_is_bit_identical_to_stable_baselines3s_and_checks_lengths():
    params = [th.randn(7, 3), th.randn(3)]
    targets = [th.randn(7, 3), th.randn(3)]
    expected = [t.clone() for t in targets]
    sb3_polyak_update(params, expected, 0.005)
    polyak_update(params, targets, 0.005)
    assert all(th.equal(a, b) for a, b in zip(targets, expected, strict=True))
    with pytest.raises(ValueError, match="as many targets"):
        polyak_update(params, targets[:1], 0.1)


def test_frozen_keeps_input_gradients_skips_parameter_gradients_and_restores():
    net = nn.Linear(3, 1)
    net.bias.requires_grad_(False)  # a parameter the caller froze stays frozen afterwards
    x = th.randn(4, 3, requires_grad=True)
    with frozen(net):
        net(x).sum().backward()
    th.testing.assert_close(x.grad, net.weight.detach().expand(4, 3))
    assert net.weight.grad is None
    assert net.weight.requires_grad and not net.bias.requires_grad


def test_lsdpg_defaults_use_batched_critics_and_fused_adam_and_respect_the_users_choice():
    model = LSDPG("MlpPolicy", "Pendulum-v1", policy_kwargs=SMALL)
    assert isinstance(model.critic, EnsembleCritic) and isinstance(model.critic_target, EnsembleCritic)
    assert model.critic.optimizer.defaults["fused"] and model.actor.optimizer.defaults["fused"]
    chosen = LSDPG(
        "MlpPolicy",
        "Pendulum-v1",
        policy_kwargs={**SMALL, "batched_critics": False, "optimizer_kwargs": {"foreach": True}},
    )
    assert not isinstance(chosen.critic, EnsembleCritic) and len(chosen.critic.q_networks) == 2
    assert chosen.critic.optimizer.defaults["foreach"] and not chosen.critic.optimizer.defaults["fused"]
    spectral = LSDPG("MlpPolicy", "Pendulum-v1", policy_kwargs={**SMALL, "critic_spectral_norm": True})
    assert not isinstance(spectral.critic, EnsembleCritic)  # spectral-norm critics stay separate
    sgd = LSDPG("MlpPolicy", "Pendulum-v1", policy_kwargs={**SMALL, "optimizer_class": th.optim.SGD})
    assert "fused" not in sgd.policy.optimizer_kwargs


def test_cost_aware_lsdpg_batches_its_cost_critics_too():
    model = SafeLSDPG("MlpPolicy", "ConstrainedPendulum-v1", cost_limit=0.0, policy_kwargs=SMALL)
    assert isinstance(model.policy.cost_critic, EnsembleCritic)
    assert isinstance(model.policy.cost_critic_target, EnsembleCritic)


def test_terms_off_with_the_fast_defaults_tracks_td3_to_rounding():
    """The exact equality is ``test_lsdpg.py::test_all_terms_off_is_noise_free_td3`` (separate critics, loop
    Adam); with batched critics and fused Adam the same 150 updates stay within float rounding of TD3's, and
    the neighbour terms move the parameters by orders of magnitude more."""
    common = {"batch_size": 32, "learning_starts": 0, "buffer_size": 5_000, "seed": 3}
    policy = {**SMALL, "lipschitz_actor": None}
    td3 = TD3("MlpPolicy", "Pendulum-v1", action_noise=None, policy_kwargs=SMALL, **common).learn(150)
    off = LSDPG("MlpPolicy", "Pendulum-v1", virtual_weight=0.0, proximal_coef=0.0, policy_kwargs=policy, **common)
    on = LSDPG("MlpPolicy", "Pendulum-v1", policy_kwargs=policy, **common)

    def gap(model) -> float:
        actor = max(
            float((a - b).detach().abs().max())
            for a, b in zip(model.actor.parameters(), td3.actor.parameters(), strict=True)
        )
        obs = th.as_tensor(td3.replay_buffer.observations[:150, 0])
        actions = th.as_tensor(td3.replay_buffer.actions[:150, 0])
        with th.no_grad():
            values = zip(model.critic(obs, actions), td3.critic(obs, actions), strict=True)
            critic = max(float((a - b).abs().max()) for a, b in values)
        return max(actor, critic)

    assert gap(off.learn(150)) < 1e-5
    assert gap(on.learn(150)) > 1e-3


def test_a_model_saved_with_separate_critics_loads_into_batched_ones_and_continues(tmp_path):
    policy = {**SMALL, "batched_critics": False}
    old = LSDPG("MlpPolicy", "Pendulum-v1", seed=0, batch_size=32, learning_starts=20, policy_kwargs=policy)
    old.learn(120)
    old.save(tmp_path / "old")
    new = LSDPG.load(tmp_path / "old", custom_objects={"policy_kwargs": SMALL})
    assert isinstance(new.critic, EnsembleCritic)
    obs, actions = th.randn(16, 3), th.rand(16, 1) * 2 - 1
    with th.no_grad():
        for a, b in zip(old.critic(obs, actions), new.critic(obs, actions), strict=True):
            th.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)
    # Adam's moments, member by member, under the stacked parameter.
    old_state = old.critic.optimizer.state[old.critic.q_networks[1][2].weight]
    new_state = new.critic.optimizer.state[new.critic.q_ensemble.layers[2].weight]
    assert th.equal(new_state["exp_avg"][1], old_state["exp_avg"])
    assert th.equal(new_state["exp_avg_sq"][1], old_state["exp_avg_sq"])
    assert th.equal(new_state["step"], old_state["step"])
    new.set_env(gym.make("Pendulum-v1"))
    new.learn(40, reset_num_timesteps=False)
    assert new.num_timesteps == 160
