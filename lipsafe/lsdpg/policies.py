"""LSDPG's policy: a spectral-norm Lipschitz actor and twin critics (optionally Lipschitz too), docs/design.md §5.

The policy extends stable-baselines3's ``TD3Policy``: same constructor, same ``actor``/``critic``/
targets, same ``predict``. What changes is the actor's ``mu`` (a :class:`~lipsafe.nn.LipschitzMLP`
with target constant ``lipschitz_actor``) and, with ``critic_spectral_norm=True``, the critics' Q
networks. Constants are in the units the networks see: (``VecNormalize``-)normalised observations
and actions scaled to ``[-1, 1]``.

Why this module is long: SB3's pattern of one flat typed constructor per policy alias (``MlpPolicy``,
``CnnPolicy``, ``MultiInputPolicy``) repeats the keyword list three times.
"""

from __future__ import annotations

import warnings
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import get_parameters_by_name
from stable_baselines3.td3.policies import Actor, TD3Policy
from torch import nn

from lipsafe.common.cost_critics import build_cost_critics
from lipsafe.common.ensemble import EnsembleCritic
from lipsafe.nn import LipschitzLinear, LipschitzMLP, certified_lipschitz

# State-dict names of spectral normalisation's power-iteration vectors (buffers, not parameters).
SPECTRAL_NORM_BUFFERS = ("._u", "._v")


def features_extractor_lipschitz(extractor: nn.Module) -> float | None:
    """Certified Lipschitz bound of an observation features extractor, in the metric of SB3's
    preprocessed observations (one-hot / float, images scaled to ``[0, 1]``): flattening and concatenation
    are 1-Lipschitz; SB3's ``NatureCNN`` is bounded layer by layer (:func:`~lipsafe.nn.conv2d_lipschitz`
    for its convolutions), from its current weights.

    ``None`` for extractors lipsafe cannot certify (BatchNorm, dropout, custom modules): the actor's bound
    is then not certified and LSDPG falls back on the empirical estimate.
    """
    if isinstance(extractor, (FlattenExtractor, nn.Flatten)):
        return 1.0
    if isinstance(extractor, NatureCNN):  # convolutions, ReLU, flatten, then a linear layer and ReLU
        return certified_lipschitz(extractor.cnn) * certified_lipschitz(extractor.linear)
    if isinstance(extractor, CombinedExtractor):
        # Entry-wise maps concatenated: ‖Δf‖² = Σ‖Δf_k‖² ≤ Σ L_k² ‖Δx_k‖² ≤ max L_k² ‖Δx‖².
        bounds = [features_extractor_lipschitz(sub) for sub in extractor.extractors.values()]
        return None if any(bound is None for bound in bounds) else max(bounds)
    return None


def fused_optimizer_kwargs(
    optimizer_class: type[th.optim.Optimizer], optimizer_kwargs: dict[str, Any] | None
) -> dict[str, Any]:
    """``optimizer_kwargs`` with ``fused=True`` added for Adam / AdamW when the user chose no implementation
    (stable-baselines3's default runs torch's per-tensor loop on a CPU: a few dozen small ops per tensor)."""
    kwargs = dict(optimizer_kwargs or {})
    if optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"fused", "foreach"} & kwargs.keys():
        kwargs["fused"] = True
    return kwargs


class LipschitzActor(Actor):
    """TD3's actor whose ``mu`` is a :class:`~lipsafe.nn.LipschitzMLP` ending in ``tanh``.

    :param lipschitz_actor: target Lipschitz constant of observation → scaled action; ``None`` keeps
        stable-baselines3's unconstrained MLP (then LSDPG with every term off is exactly TD3).
    :param n_power_iterations: spectral normalisation's power-iteration steps per training forward.
    :param lipschitz_budget: how ``mu`` spends ``lipschitz_actor``: ``"layer"`` (each layer's norm fixed at
        ``L^(1/n)``) or ``"product"`` (free layers, only the product of their norms held at ``L``).
    (Other parameters: as stable-baselines3's ``Actor``.)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        lipschitz_actor: float | None = 20.0,
        n_power_iterations: int = 1,
        lipschitz_budget: str = "layer",
    ):
        super().__init__(
            observation_space, action_space, net_arch, features_extractor, features_dim, activation_fn, normalize_images
        )
        self.lipschitz_actor = lipschitz_actor
        self.n_power_iterations = n_power_iterations
        self.lipschitz_budget = lipschitz_budget
        if lipschitz_actor is not None:
            self.mu = LipschitzMLP(
                features_dim,
                get_action_dim(self.action_space),
                net_arch,
                lipschitz=lipschitz_actor,
                activation_fn=activation_fn,
                squash_output=True,
                n_power_iterations=n_power_iterations,
                budget=lipschitz_budget,
            )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            lipschitz_actor=self.lipschitz_actor,
            n_power_iterations=self.n_power_iterations,
            lipschitz_budget=self.lipschitz_budget,
        )
        return data

    def certified_lipschitz(self) -> float | None:
        """Certified bound of observation → scaled action (exact spectral norms, docs/design.md §2);
        ``None`` when the features extractor cannot be certified."""
        extractor = features_extractor_lipschitz(self.features_extractor)
        return None if extractor is None else extractor * certified_lipschitz(self.mu)


class LipschitzCritic(ContinuousCritic):
    """SB3's ``ContinuousCritic``, optionally with spectral-norm Q networks of target constant ``lipschitz_critic``.

    A Q network's constant is with respect to the concatenated ``(features, action)`` vector; since
    ``‖(Δs, Δa)‖₂ ≤ ‖Δs‖₂ + ‖Δa‖₂`` it also bounds ``Q`` with respect to ``d_SA`` (docs/design.md §2).

    :param critic_spectral_norm: build the Q networks as :class:`~lipsafe.nn.LipschitzMLP`.
    :param lipschitz_critic: their target constant, in value units per unit of ``d_SA``.
    (Other parameters: as stable-baselines3's ``ContinuousCritic``.)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = True,
        critic_spectral_norm: bool = False,
        lipschitz_critic: float = 100.0,
        n_power_iterations: int = 1,
    ):
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn,
            normalize_images,
            n_critics,
            share_features_extractor,
        )
        self.critic_spectral_norm = critic_spectral_norm
        self.lipschitz_critic = lipschitz_critic
        if critic_spectral_norm:
            action_dim = get_action_dim(self.action_space)
            self.q_networks = []
            for idx in range(n_critics):
                q_net = LipschitzMLP(
                    features_dim + action_dim,
                    1,
                    net_arch,
                    lipschitz=lipschitz_critic,
                    activation_fn=activation_fn,
                    n_power_iterations=n_power_iterations,
                )
                self.add_module(f"qf{idx}", q_net)  # replaces the unconstrained network of the same name
                self.q_networks.append(q_net)

    def certified_lipschitz(self) -> float | None:
        """Largest certified bound over the Q networks, with respect to ``d_SA`` (``None``: the features
        extractor cannot be certified)."""
        extractor = features_extractor_lipschitz(self.features_extractor)
        if extractor is None:
            return None
        return max(max(extractor, 1.0) * certified_lipschitz(q_net) for q_net in self.q_networks)


class LSDPGPolicy(TD3Policy):
    """Actor and twin critics for :class:`~lipsafe.LSDPG` (stable-baselines3's ``TD3Policy`` otherwise).

    :param lipschitz_actor: target Lipschitz constant of the actor (normalised observation → action in
        ``[-1, 1]``); ``None``: stable-baselines3's unconstrained actor. The default was chosen on
        Pendulum-v1 (docs/results.md). Every layer's norm is fixed at ``L^(1/n)``, so the initial network
        is steeper for a larger ``L``: on a small network (``net_arch=[16]``) or low-dimensional
        observations the default can start too steep to learn (``benchmarks/actor_diagnostics.py init``
        measures the initial tanh saturation); choose a smaller ``L`` there.
    :param lipschitz_budget: how the actor spends ``lipschitz_actor`` (:class:`~lipsafe.nn.LipschitzMLP`'s
        ``budget``): ``"layer"``, each layer's norm fixed at ``L^(1/n)``; ``"product"``, the layers free
        (stable-baselines3's initialisation) and only the product of their norms held at ``L``.
    :param critic_spectral_norm: spectral-normalise the Q networks too; their certified bound then
        supplies ``L_Q`` when LSDPG's ``lipschitz_q`` is ``"auto"``.
    :param lipschitz_critic: target constant of each Q network (with ``critic_spectral_norm``).
    :param n_power_iterations: spectral normalisation's power-iteration steps per training forward.
    :param cost_critics: also build twin cost critics ``cost_critic`` / ``cost_critic_target`` (set by
        :class:`~lipsafe.SafeLSDPG`).
    :param batched_critics: run the twin critics (and cost critics) as one
        :class:`~lipsafe.common.ensemble.EnsembleCritic` (one batched matmul per layer for both); ``False`` keeps
        stable-baselines3's separate networks. Spectral-norm critics are always separate.
    (Other parameters: as stable-baselines3's ``TD3Policy``; ``net_arch`` defaults to ``[400, 300]``.
    With ``th.optim.Adam`` / ``AdamW`` and neither ``fused`` nor ``foreach`` in ``optimizer_kwargs``, the
    optimizers are built with ``fused=True``: one kernel per step instead of a Python loop over the
    tensors — the same update up to floating-point rounding, and the largest single saving per update on
    a CPU (``benchmarks/investigations/optimizer_step.py``).)
    """

    actor: LipschitzActor
    actor_target: LipschitzActor
    critic: LipschitzCritic | EnsembleCritic
    critic_target: LipschitzCritic | EnsembleCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        lipschitz_actor: float | None = 20.0,
        critic_spectral_norm: bool = False,
        lipschitz_critic: float = 100.0,
        n_power_iterations: int = 1,
        cost_critics: bool = False,
        batched_critics: bool = True,
        lipschitz_budget: str = "layer",
    ):
        # Read by make_actor/make_critic, which TD3Policy.__init__ calls through _build.
        self.lipschitz_budget = lipschitz_budget
        self.cost_critics = cost_critics
        self.batched_critics = batched_critics
        optimizer_kwargs = fused_optimizer_kwargs(optimizer_class, optimizer_kwargs)
        self.lipschitz_actor = lipschitz_actor
        self.critic_spectral_norm = critic_spectral_norm
        self.lipschitz_critic = lipschitz_critic
        self.n_power_iterations = n_power_iterations
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            lipschitz_actor=self.lipschitz_actor,
            critic_spectral_norm=self.critic_spectral_norm,
            lipschitz_critic=self.lipschitz_critic,
            n_power_iterations=self.n_power_iterations,
            cost_critics=self.cost_critics,
            batched_critics=self.batched_critics,
            lipschitz_budget=self.lipschitz_budget,
        )
        return data

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        if self.lipschitz_actor is not None and features_extractor_lipschitz(self.actor.features_extractor) is None:
            warnings.warn(
                f"LSDPG cannot certify the features extractor {type(self.actor.features_extractor).__name__} "
                "(it certifies FlattenExtractor, NatureCNN and CombinedExtractor over them): the actor's "
                "Lipschitz bound is not certified, so lipschitz/actor is not logged and L_pi is the empirical "
                "estimate (lipschitz/actor_empirical); pass lipschitz_actor=None to say so explicitly",
                stacklevel=4,
            )
        if self.cost_critics:  # the cost-aware LSDPG (cost_limit=...)
            build_cost_critics(self, lr_schedule)

    def set_training_mode(self, mode: bool) -> None:
        networks = [self.actor, self.critic, *([self.cost_critic] if self.cost_critics else [])]
        if self.training == mode and all(network.training == mode for network in networks):
            return  # already so (train() and collect_rollouts() set it every step): no walk over the modules
        super().set_training_mode(mode)
        if self.cost_critics:
            self.cost_critic.set_training_mode(mode)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> LipschitzActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return LipschitzActor(
            **actor_kwargs,
            lipschitz_actor=self.lipschitz_actor,
            n_power_iterations=self.n_power_iterations,
            lipschitz_budget=self.lipschitz_budget,
        ).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        if self.batched_critics and not self.critic_spectral_norm:
            return EnsembleCritic(**critic_kwargs).to(self.device)
        return LipschitzCritic(
            **critic_kwargs,
            critic_spectral_norm=self.critic_spectral_norm,
            lipschitz_critic=self.lipschitz_critic,
            n_power_iterations=self.n_power_iterations,
        ).to(self.device)

    def certified_lipschitz(self) -> float | None:
        """The actor's certified constant (read by :class:`~lipsafe.SafetyMetricsCallback`; ``None``: not certified)."""
        return self.actor.certified_lipschitz()

    def spectral_norm_buffers(self) -> tuple[list[th.Tensor], list[th.Tensor]]:
        """Power-iteration vectors ``u``, ``v`` of the online networks and of their targets, in matching order."""
        online = get_parameters_by_name(self.actor, SPECTRAL_NORM_BUFFERS) + get_parameters_by_name(
            self.critic, SPECTRAL_NORM_BUFFERS
        )
        target = get_parameters_by_name(self.actor_target, SPECTRAL_NORM_BUFFERS) + get_parameters_by_name(
            self.critic_target, SPECTRAL_NORM_BUFFERS
        )
        return online, target

    @th.no_grad()
    def refresh_target_normalisation(self) -> None:
        """One power-iteration step on each spectral-norm layer of the target networks.

        Polyak averaging moves the targets' *parameters* only, and targets run in eval mode, where
        spectral normalisation never updates its ``u``, ``v`` buffers: without this step a target would
        divide its drifting weights by the largest singular value of its *initial* weights.
        """
        targets = [self.actor_target, self.critic_target] + ([self.cost_critic_target] if self.cost_critics else [])
        for network in targets:
            for module in network.modules():
                if isinstance(module, LipschitzLinear):
                    module.power_iteration()


MlpPolicy = LSDPGPolicy


class CnnPolicy(LSDPGPolicy):
    """:class:`LSDPGPolicy` for image observations (SB3's ``NatureCNN``, certified from its weights by
    :func:`~lipsafe.nn.conv2d_lipschitz`; ``lipschitz_actor`` constrains the MLP after it); same parameters."""

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        lipschitz_actor: float | None = 20.0,
        critic_spectral_norm: bool = False,
        lipschitz_critic: float = 100.0,
        n_power_iterations: int = 1,
        cost_critics: bool = False,
        batched_critics: bool = True,
        lipschitz_budget: str = "layer",
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
            lipschitz_actor,
            critic_spectral_norm,
            lipschitz_critic,
            n_power_iterations,
            cost_critics,
            batched_critics,
            lipschitz_budget,
        )


class MultiInputPolicy(LSDPGPolicy):
    """:class:`LSDPGPolicy` for Dict observations (``CombinedExtractor``); same parameters."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        lipschitz_actor: float | None = 20.0,
        critic_spectral_norm: bool = False,
        lipschitz_critic: float = 100.0,
        n_power_iterations: int = 1,
        cost_critics: bool = False,
        batched_critics: bool = True,
        lipschitz_budget: str = "layer",
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            share_features_extractor,
            lipschitz_actor,
            critic_spectral_norm,
            lipschitz_critic,
            n_power_iterations,
            cost_critics,
            batched_critics,
            lipschitz_budget,
        )
