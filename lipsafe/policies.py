"""Parametric policies of the thesis (docs/design.md §6, thesis §1.3): linear, RBF and MLP, plus a Gaussian wrapper.

All are stable-baselines3 ``BasePolicy`` subclasses acting in the environment's own action units
(not scaled to ``[-1, 1]``): ``predict`` clips to the action Box. Their parameters can be read and
written as one flat vector (:meth:`DeterministicPolicy.get_flat` / :meth:`~DeterministicPolicy.set_flat`),
which is what PGPE perturbs and DPO regresses.
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters


def _check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> tuple[int, int]:
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise TypeError(f"lipsafe's parametric policies need a 1-D Box observation space, got {observation_space}")
    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise TypeError(f"lipsafe's parametric policies need a 1-D Box action space, got {action_space}")
    return observation_space.shape[0], action_space.shape[0]


class FlatParameters:
    """Read and write all of a module's parameters as one vector (what PGPE perturbs and DPO regresses)."""

    @property
    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def get_flat(self) -> np.ndarray:
        """All parameters as one float64 vector (in ``self.parameters()`` order)."""
        return parameters_to_vector(self.parameters()).detach().cpu().double().numpy()

    def set_flat(self, flat: np.ndarray) -> None:
        """Write a vector from :meth:`get_flat` back into the parameters."""
        flat = np.asarray(flat, dtype=np.float64).reshape(-1)
        if flat.shape != (self.n_parameters,):
            raise ValueError(f"expected {self.n_parameters} parameters, got {flat.shape[0]}")
        vector_to_parameters(th.as_tensor(flat, dtype=th.float32, device=self.device), self.parameters())


class DeterministicPolicy(FlatParameters, BasePolicy):
    """Base of the parametric policies: ``predict`` returns :meth:`mean_actions`, clipped to the Box.

    :param observation_space: a 1-D Box.
    :param action_space: a 1-D Box; actions are in its own units.
    """

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, **kwargs: Any):
        self.obs_dim, self.action_dim = _check_spaces(observation_space, action_space)
        super().__init__(observation_space, action_space, squash_output=False, **kwargs)

    @abstractmethod
    def mean_actions(self, observations: th.Tensor) -> th.Tensor:
        """The deterministic action ``(B, action_dim)`` for observations ``(B, obs_dim)``, in env units."""

    def forward(self, observations: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(observations, deterministic)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self.mean_actions(observation.float().reshape(-1, self.obs_dim))


class LinearInFeatures(DeterministicPolicy):
    """A deterministic policy ``a = Wᵀ φ(s) + b`` that is linear in its parameters (``self.linear``)."""

    linear: nn.Linear

    @abstractmethod
    def features(self, observations: th.Tensor) -> th.Tensor:
        """``φ(s)``, shape ``(B, n_features)``."""

    def mean_actions(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.features(observations))

    def fit_actions(self, observations: np.ndarray, actions: np.ndarray) -> float:
        """Set the parameters to the least-squares fit of ``actions`` at ``observations`` (e.g. to start
        from a known safe controller); returns the root-mean-square error of the fit.

        :param observations: ``(N, obs_dim)``.
        :param actions: ``(N, action_dim)``, in env units.
        """
        obs = th.as_tensor(np.asarray(observations, dtype=np.float32)).reshape(-1, self.obs_dim)
        target = np.asarray(actions, dtype=np.float64).reshape(len(obs), self.action_dim)
        design = self.features(obs).detach().double().cpu().numpy()
        if self.linear.bias is not None:
            design = np.hstack([design, np.ones((len(design), 1))])
        solution, *_ = np.linalg.lstsq(design, target, rcond=None)
        with th.no_grad():
            self.linear.weight.copy_(th.as_tensor(solution[: self.linear.in_features].T))
            if self.linear.bias is not None:
                self.linear.bias.copy_(th.as_tensor(solution[-1]))
        return float(np.sqrt(np.mean((design @ solution - target) ** 2)))


class LinearPolicy(LinearInFeatures):
    """``a = θᵀ s + b`` (thesis eq. 1.18 with φ the identity).

    :param observation_space: a 1-D Box.
    :param action_space: a 1-D Box.
    :param lr_schedule: unused (stable-baselines3 passes it to every policy).
    :param bias: learn the offset ``b``.
    :param initial_gain: optional initial ``θᵀ`` as an ``(action_dim, obs_dim)`` matrix (e.g. ``−K`` of a
        stabilising controller); default zeros.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        bias: bool = True,
        initial_gain: np.ndarray | Sequence[Sequence[float]] | None = None,
    ):
        super().__init__(observation_space, action_space)
        self.bias = bias
        self.initial_gain = None if initial_gain is None else np.asarray(initial_gain, dtype=np.float64).tolist()
        self.linear = nn.Linear(self.obs_dim, self.action_dim, bias=bias)
        gain = th.zeros(self.action_dim, self.obs_dim)
        if initial_gain is not None:
            gain = th.as_tensor(np.asarray(initial_gain, dtype=np.float32))
            if gain.shape != (self.action_dim, self.obs_dim):
                raise ValueError(
                    f"initial_gain must have shape (action_dim, obs_dim) = ({self.action_dim}, {self.obs_dim}), "
                    f"got {tuple(gain.shape)}"
                )
        with th.no_grad():
            self.linear.weight.copy_(gain)
            if bias:
                self.linear.bias.zero_()

    def features(self, observations: th.Tensor) -> th.Tensor:
        return observations

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(bias=self.bias, initial_gain=self.initial_gain)
        return data


class RBFPolicy(LinearInFeatures):
    """``a = Wᵀ φ(s) + b`` with Gaussian features on a grid of centres (thesis eq. 1.19).

    ``φ_i(s) = exp(−½ Σ_d ((s_d − c_{i,d}) / w_d)²)`` for centres ``c_i`` on a regular grid of
    ``n_centres`` per dimension over ``[low, high]``.

    :param observation_space: a 1-D Box.
    :param action_space: a 1-D Box.
    :param lr_schedule: unused.
    :param n_centres: centres per observation dimension (an int or one per dimension).
    :param low: lower corner of the grid (default: the observation space's bounds, which must be finite).
    :param high: upper corner of the grid.
    :param widths: ``w_d`` per dimension (default: the grid spacing).
    :param bias: learn the offset ``b``.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        n_centres: int | Sequence[int] = 5,
        low: Sequence[float] | None = None,
        high: Sequence[float] | None = None,
        widths: Sequence[float] | float | None = None,
        bias: bool = True,
    ):
        super().__init__(observation_space, action_space)
        counts = np.broadcast_to(np.asarray(n_centres, dtype=int), (self.obs_dim,)).copy()
        if (counts < 1).any():
            raise ValueError(f"n_centres must be >= 1 per dimension, got {n_centres}")
        low_arr = np.asarray(observation_space.low if low is None else low, dtype=np.float64).reshape(-1)
        high_arr = np.asarray(observation_space.high if high is None else high, dtype=np.float64).reshape(-1)
        if not (np.isfinite(low_arr).all() and np.isfinite(high_arr).all()):
            raise ValueError(
                "RBFPolicy needs a finite grid: the observation space is unbounded, so pass low= and high= "
                "(the region where the centres go)"
            )
        if low_arr.shape != (self.obs_dim,) or high_arr.shape != (self.obs_dim,) or (high_arr < low_arr).any():
            raise ValueError(f"low and high must hold {self.obs_dim} values with low <= high")
        axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(low_arr, high_arr, counts, strict=True)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.obs_dim)
        spacing = np.where(counts > 1, (high_arr - low_arr) / np.maximum(counts - 1, 1), 1.0)
        width_arr = np.broadcast_to(
            np.asarray(spacing if widths is None else widths, dtype=np.float64), (self.obs_dim,)
        )
        if not (width_arr > 0).all():
            raise ValueError(f"widths must be > 0, got {widths}")
        self.n_centres, self.low, self.high = counts.tolist(), low_arr.tolist(), high_arr.tolist()
        self.widths = None if widths is None else np.asarray(widths, dtype=np.float64).tolist()
        self.bias = bias
        self.register_buffer("centres", th.as_tensor(centres, dtype=th.float32))
        self.register_buffer("inverse_widths", th.as_tensor(1.0 / width_arr, dtype=th.float32))
        self.linear = nn.Linear(len(centres), self.action_dim, bias=bias)
        with th.no_grad():
            self.linear.weight.zero_()
            if bias:
                self.linear.bias.zero_()

    def features(self, observations: th.Tensor) -> th.Tensor:
        """``φ(s)``, shape ``(B, n_features)``."""
        scaled = (observations[:, None, :] - self.centres[None]) * self.inverse_widths
        return th.exp(-0.5 * (scaled**2).sum(dim=-1))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(n_centres=self.n_centres, low=self.low, high=self.high, widths=self.widths, bias=self.bias)
        return data


class MlpPolicy(DeterministicPolicy):
    """A deterministic MLP ``a = f(s)`` in the action space's units.

    :param observation_space: a 1-D Box.
    :param action_space: a 1-D Box.
    :param lr_schedule: unused.
    :param net_arch: hidden layer sizes.
    :param activation_fn: hidden activation.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        net_arch: Sequence[int] = (16,),
        activation_fn: type[nn.Module] = nn.Tanh,
    ):
        super().__init__(observation_space, action_space)
        self.net_arch, self.activation_fn = list(net_arch), activation_fn
        self.net = nn.Sequential(*create_mlp(self.obs_dim, self.action_dim, self.net_arch, activation_fn))

    def mean_actions(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(net_arch=self.net_arch, activation_fn=self.activation_fn)
        return data


POLICY_CLASSES: dict[str, type[DeterministicPolicy]] = {
    "LinearPolicy": LinearPolicy,
    "RBFPolicy": RBFPolicy,
    "MlpPolicy": MlpPolicy,
}


def gaussian_log_prob(mean: th.Tensor, log_std: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """``log N(a; μ, diag σ²)`` summed over the last dimension (thesis eq. 1.20)."""
    z = (actions - mean) * th.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(dim=-1)


class GaussianPolicy(FlatParameters, BasePolicy):
    """``a ~ N(μ_θ(s), diag σ²)`` around a deterministic policy, with learnable ``log σ`` (thesis eq. 1.20).

    ``predict(deterministic=True)`` returns the mean action; otherwise a sample (both clipped to the
    Box by ``predict``). :meth:`log_prob` is of the *unclipped* sample.

    :param observation_space: a 1-D Box.
    :param action_space: a 1-D Box.
    :param lr_schedule: unused.
    :param mean_policy: ``"LinearPolicy"``, ``"RBFPolicy"``, ``"MlpPolicy"`` or a
        :class:`DeterministicPolicy` subclass.
    :param mean_policy_kwargs: its keyword arguments.
    :param log_std_init: initial ``log σ`` (one value for every action dimension).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Any = None,
        mean_policy: str | type[DeterministicPolicy] = "LinearPolicy",
        mean_policy_kwargs: dict[str, Any] | None = None,
        log_std_init: float = 0.0,
    ):
        _, action_dim = _check_spaces(observation_space, action_space)
        super().__init__(observation_space, action_space, squash_output=False)
        if isinstance(mean_policy, str):
            if mean_policy not in POLICY_CLASSES:
                raise ValueError(f"unknown mean_policy {mean_policy!r}; choose one of {sorted(POLICY_CLASSES)}")
            mean_policy = POLICY_CLASSES[mean_policy]
        self.mean_policy_class = mean_policy
        self.mean_policy_kwargs = dict(mean_policy_kwargs or {})
        self.log_std_init = float(log_std_init)
        self.mean = mean_policy(observation_space, action_space, **self.mean_policy_kwargs)
        self.log_std = nn.Parameter(th.full((action_dim,), self.log_std_init))

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        mean = self.mean.mean_actions(observation.float().reshape(-1, self.mean.obs_dim))
        if deterministic:
            return mean
        return mean + th.exp(self.log_std) * th.randn_like(mean)

    def forward(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic)

    def log_prob(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``log π(a | s)`` per row."""
        return gaussian_log_prob(self.mean.mean_actions(observations), self.log_std, actions)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            mean_policy=self.mean_policy_class,
            mean_policy_kwargs=self.mean_policy_kwargs,
            log_std_init=self.log_std_init,
        )
        return data
