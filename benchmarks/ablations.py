"""SafeLSDPG with one mechanism taken out: the ablations of `safe-improvement-ablation.yml`, kept out of the
product's constructor (docs/design.md §5b).

Importing this module registers ``--algo safe_lsdpg_ablation`` with the zoo; the suite names it in
``gym_packages``, so it is imported in every worker too::

    lipsafe-zoo benchmark --suite safe-improvement-ablation -f logs -o benchmarks/results/safe_improvement_ablation

- ``no_shield``: every actor action is executed (and nothing pulls the actor toward a refused one);
- ``no_multiplier``: ``λ = 0`` in the actor loss, the multiplier never updated;
- ``critic_threshold``: the cost critic's own value at ``(s, a)`` instead of its Lipschitz bound over the
  executed neighbours, a plain threshold as Recovery RL has.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any, Literal, get_args

import numpy as np
import torch as th

from lipsafe import SafeLSDPG
from lipsafe.common.buffers import Neighbours
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.lsdpg import LSDPG
from lipsafe.safe_lsdpg.certifiers import CriticShield

Ablation = Literal["no_shield", "no_multiplier", "critic_threshold"]
ABLATIONS = get_args(Ablation)


class CriticThreshold(CriticShield):
    """The cost critic's bound without the Lipschitz term: ``max_k Q_c,k(s, a)`` itself."""

    def _bounds(
        self, model: SafeLSDPG, near: Neighbours, neighbour_actions: th.Tensor
    ) -> Callable[[th.Tensor], th.Tensor]:
        obs, _ = model.policy.obs_to_tensor(model._last_obs)
        n = near.mask.shape[0]

        def bound_of(candidates: th.Tensor) -> th.Tensor:
            m = candidates.shape[1]
            rows = intervals.map_obs(lambda o: o.repeat_interleave(m, dim=0), obs)
            return model._cost_values(rows, candidates.reshape(n * m, -1)).reshape(n, m)

        return bound_of


class SafeLSDPGAblation(SafeLSDPG):
    """:class:`~lipsafe.SafeLSDPG` with one mechanism taken out.

    :param ablation: ``"no_shield"``, ``"no_multiplier"`` or ``"critic_threshold"`` (the module's docs).
    :param kwargs: SafeLSDPG's keywords.
    """

    def __init__(self, policy: Any, env: Any, ablation: Ablation = "no_shield", **kwargs: Any):
        if ablation not in ABLATIONS:
            raise ValueError(f"ablation must be one of {', '.join(ABLATIONS)}, got {ablation!r}")
        self.ablation = ablation
        init = kwargs.pop("_init_setup_model", True)
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        if ablation == "critic_threshold" and self.certificate is not None:
            raise ValueError("the critic_threshold ablation replaces the cost critic's bound: leave certificate None")
        if ablation == "no_shield":  # nothing is refused, so nothing pulls the actor
            self.shield = replace(self.shield, coef=0.0)
        if init:
            self._setup_model()

    def _setup_model(self) -> None:
        if self.ablation == "critic_threshold" and getattr(self, "certifier", None) is None:
            self.certifier = CriticThreshold(self.shield, self.n_envs)  # SafeLSDPG keeps a certifier it finds
        super()._setup_model()

    def _sample_action(
        self, learning_starts: int, action_noise: None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.ablation != "no_shield":
            return super()._sample_action(learning_starts, action_noise, n_envs)
        self._shielded = False
        return LSDPG._sample_action(self, learning_starts, action_noise, n_envs)  # the actor's action, unshielded

    def _before_updates(self) -> None:
        if self.ablation != "no_multiplier":
            super()._before_updates()

    def _multiplier(self) -> float:
        return 0.0 if self.ablation == "no_multiplier" else super()._multiplier()


def _register() -> None:
    from zoo.registry import ALGOS, register

    if "safe_lsdpg_ablation" not in ALGOS:
        spec = ALGOS["safe_lsdpg"]
        register("safe_lsdpg_ablation", SafeLSDPGAblation, sampler=spec.sampler, exploration=spec.exploration)


_register()
