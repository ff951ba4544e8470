"""Twin critics as one batched ensemble: one batched matmul per layer for every member (issue 23).

Stable-baselines3 runs TD3's twin critics as separate networks: per layer, one matmul, one bias add and
one activation *per critic*, forward and backward, and one optimizer loop over each critic's tensors.
:class:`EnsembleCritic` stacks the members' weights (``(n_critics, out, in)``) and runs all of them in one
``baddbmm`` per layer. The maths is the same (each member sees the same input and keeps its own
weights); the floating-point rounding of a batched matmul may differ from a plain one in the last bit.

The members are initialised by building stable-baselines3's own critic networks and stacking their
weights, so for a given seed an :class:`EnsembleCritic` starts from exactly the weights of the
``ContinuousCritic`` it replaces, and a state dict saved in the separate layout (``qf0.0.weight``, …)
loads into it (:meth:`EnsembleCritic._load_from_state_dict` stacks it).
"""

from __future__ import annotations

from typing import Any

import torch as th
import torch.nn.functional as F
from stable_baselines3.common.policies import ContinuousCritic
from torch import nn


class EnsembleLinear(nn.Module):
    """Independent linear layers (members) applied in one batched matmul.

    :param weight: the members' weights, ``(n_members, out_features, in_features)`` (copied).
    :param bias: the members' biases, ``(n_members, out_features)`` (copied).
    """

    def __init__(self, weight: th.Tensor, bias: th.Tensor):
        super().__init__()
        if weight.dim() != 3 or bias.shape != weight.shape[:2]:
            shapes = f"{tuple(weight.shape)} and {tuple(bias.shape)}"
            raise ValueError(f"EnsembleLinear needs weight (n, out, in) and bias (n, out), got {shapes}")
        self.weight = nn.Parameter(weight.detach().clone())
        self.bias = nn.Parameter(bias.detach().clone())

    @classmethod
    def stack(cls, linears: list[nn.Linear]) -> EnsembleLinear:
        """The ensemble whose members are copies of ``linears`` (same shapes)."""
        return cls(th.stack([linear.weight for linear in linears]), th.stack([linear.bias for linear in linears]))

    def forward(self, x: th.Tensor) -> th.Tensor:
        """``(n, B, in)`` → ``(n, B, out)``; a ``(B, in)`` input is shared by every member."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.weight.shape[0], -1, -1)
        return th.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))

    def member(self, x: th.Tensor, index: int) -> th.Tensor:
        """Member ``index`` alone on ``(B, in)`` (gradients reach that member's slice only)."""
        return F.linear(x, self.weight[index], self.bias[index])

    def extra_repr(self) -> str:
        n, out_features, in_features = self.weight.shape
        return f"n_members={n}, in_features={in_features}, out_features={out_features}"


class EnsembleMLP(nn.Module):
    """An MLP ensemble: :class:`EnsembleLinear` layers with element-wise activations between them.

    :param layers: the layers in order (``EnsembleLinear`` and parameter-free activations).
    """

    def __init__(self, layers: list[nn.Module]):
        super().__init__()
        self.layers = nn.ModuleList(layers)

    @classmethod
    def stack(cls, networks: list[nn.Sequential]) -> EnsembleMLP:
        """The ensemble of ``networks`` (stable-baselines3 MLPs of one architecture: ``nn.Linear`` and
        activations)."""
        layers: list[nn.Module] = []
        for modules in zip(*networks, strict=True):
            if isinstance(modules[0], nn.Linear):
                layers.append(EnsembleLinear.stack(list(modules)))
            elif any(True for _ in modules[0].parameters()):
                raise TypeError(f"EnsembleMLP stacks nn.Linear and parameter-free layers, got {modules[0]}")
            else:
                layers.append(modules[0])
        return cls(layers)

    def forward(self, x: th.Tensor) -> th.Tensor:
        for layer in self.layers:
            x = layer(x)
        return x

    def member(self, x: th.Tensor, index: int) -> th.Tensor:
        """Member ``index`` alone on ``(B, in)``."""
        for layer in self.layers:
            x = layer.member(x, index) if isinstance(layer, EnsembleLinear) else layer(x)
        return x


class EnsembleCritic(ContinuousCritic):
    """Stable-baselines3's ``ContinuousCritic`` with its ``n_critics`` Q networks run as one
    :class:`EnsembleMLP` (``q_ensemble``): same constructor, same ``forward`` (a tuple of ``n_critics``
    ``(B, 1)`` values) and ``q1_forward``.

    (Parameters: as stable-baselines3's ``ContinuousCritic``.)
    """

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        # SB3 built qf0, qf1, ... with its initialisation; the ensemble takes their weights.
        self.q_ensemble = EnsembleMLP.stack(self.q_networks)
        for idx in range(self.n_critics):
            delattr(self, f"qf{idx}")
        self.q_networks = []

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        # Learn the features extractor through the policy loss only when it is not shared (as SB3).
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(self.q_ensemble(th.cat([features, actions], dim=1)).unbind(0))

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.q_ensemble.member(th.cat([features, actions], dim=1), 0)

    def _load_from_state_dict(self, state_dict: dict[str, th.Tensor], prefix: str, *args: Any, **kwargs: Any) -> None:
        # A critic saved in stable-baselines3's separate layout (qf0.0.weight, qf1.0.weight, ...):
        # stack each layer's members into this layout's q_ensemble.layers.<i>.weight.
        separate = f"{prefix}qf0."
        if any(key.startswith(separate) for key in state_dict):
            for idx, layer in enumerate(self.q_ensemble.layers):
                if isinstance(layer, EnsembleLinear):
                    for name in ("weight", "bias"):
                        members = [state_dict.pop(f"{prefix}qf{k}.{idx}.{name}") for k in range(self.n_critics)]
                        state_dict[f"{prefix}q_ensemble.layers.{idx}.{name}"] = th.stack(members)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def _stacked_optimizer_state(state: dict[str, Any], critic: EnsembleCritic) -> dict[str, Any]:
    """An optimizer state dict saved for the separate layout (the features extractor's tensors, then
    ``qf0``'s, ``qf1``'s, …) rewritten for ``critic``'s stacked tensors (each member's moments stacked; the
    step count is shared)."""
    (group,) = state["param_groups"]  # SB3 builds one group per critic optimizer
    n_members = critic.n_critics
    n_layer = len(list(critic.q_ensemble.parameters()))
    n_extra = len(group["params"]) - n_members * n_layer
    ids = group["params"]
    new_state: dict[int, dict[str, Any]] = {}
    for position in range(n_extra):
        if ids[position] in state["state"]:
            new_state[position] = state["state"][ids[position]]
    for t in range(n_layer):
        members = [state["state"].get(ids[n_extra + k * n_layer + t]) for k in range(n_members)]
        if all(m is not None for m in members):
            first = members[0]
            new_state[n_extra + t] = {
                key: th.stack([m[key] for m in members]) if first[key].dim() > 0 else first[key] for key in first
            }
    return {"state": new_state, "param_groups": [{**group, "params": list(range(n_extra + n_layer))}]}


def stack_separate_critics(params: dict[str, Any], policy: nn.Module) -> dict[str, Any]:
    """Parameters saved by a model whose critics were separate networks (stable-baselines3's layout,
    ``batched_critics=False``, or saved before batched critics were the default), loaded into ``policy`` with
    :class:`EnsembleCritic` s: the critics' optimizer states are stacked to match (the network weights
    are stacked by :meth:`EnsembleCritic._load_from_state_dict`)."""
    policy_state = params.get("policy", {})
    params = dict(params)
    for name in ("critic", "cost_critic"):
        critic = getattr(policy, name, None)
        key = f"{name}.optimizer"
        if isinstance(critic, EnsembleCritic) and f"{name}.qf0.0.weight" in policy_state and key in params:
            params[key] = _stacked_optimizer_state(params[key], critic)
    return params
