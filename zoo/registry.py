"""Which algorithms the zoo can train, registered by name.

Adding an algorithm is one :func:`register` line at the bottom of this module (plus its
``hyperparams/<name>.yml``). An algorithm whose implementation has not landed is simply not registered.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm

from lipsafe import DPO, LSDPG, PGPE, REINFORCE, SafeLSDPG, TD3Lag
from lipsafe.dpo.dpo import MAX_OBSERVATION_DIM
from zoo.errors import ZooError


@dataclass(frozen=True)
class AlgoSpec:
    """An algorithm as the zoo sees it.

    :param name: the ``--algo`` name, also the stem of its hyperparameter file.
    :param cls: the stable-baselines3-style class (``learn``, ``save``, ``load``).
    :param action_spaces: action spaces it can act in.
    :param dict_observations: whether it accepts Dict observation spaces (``MultiInputPolicy``).
    :param uses_action_noise: whether ``noise_type``/``noise_std`` apply (DDPG, TD3).
    :param off_policy: whether it has a replay buffer (``--save-replay-buffer``).
    :param sampler: Optuna search space: ``trial -> hyperparameters`` (``optimize``).
    :param max_obs_dim: the most observation dimensions it handles (DPO's grid has ``bins^d`` cells).
    :param exploration: how it explores, for one that takes no action noise (the answer to
        ``--hyperparams noise_type:...`` or ``action_noise:...``).
    """

    name: str
    cls: type[BaseAlgorithm]
    action_spaces: tuple[type[spaces.Space], ...] = (spaces.Box,)
    dict_observations: bool = True
    uses_action_noise: bool = False
    off_policy: bool = True
    sampler: Callable[[Any], dict[str, Any]] | None = field(default=None, compare=False)
    max_obs_dim: int | None = None
    exploration: str = ""

    def check_spaces(self, observation_space: spaces.Space, action_space: spaces.Space, env_id: str) -> None:
        """Raise a :class:`ZooError` when this algorithm cannot act in the environment's spaces."""
        if not isinstance(action_space, self.action_spaces):
            kinds = ", ".join(s.__name__ for s in self.action_spaces)
            raise ZooError(
                f"{self.name} cannot run {env_id}: its action space is {action_space}, and {self.name} "
                f"supports only {kinds} actions; choose an environment with continuous actions"
            )
        if isinstance(observation_space, spaces.Dict) and not self.dict_observations:
            raise ZooError(
                f"{self.name} cannot run {env_id}: it has Dict observations and {self.name} needs a Box; "
                "add `env_wrapper: gymnasium.wrappers.FlattenObservation` to its config"
            )
        dims = int(np.prod(observation_space.shape or (0,)))
        if self.max_obs_dim is not None and dims > self.max_obs_dim:
            raise ZooError(
                f"{self.name} cannot run {env_id}: it has {dims} observation dimensions and {self.name} handles "
                f"at most {self.max_obs_dim} (its grid of macrostates grows as bins^dimensions); "
                "choose a low-dimensional environment"
            )


ALGOS: dict[str, AlgoSpec] = {}


def register(name: str, cls: type[BaseAlgorithm], **options: Any) -> None:
    """Make ``--algo name`` train ``cls`` (options: the fields of :class:`AlgoSpec`)."""
    if name in ALGOS:
        raise ValueError(f"algorithm {name!r} is already registered")
    ALGOS[name] = AlgoSpec(name=name, cls=cls, **options)


def get_algo(name: str) -> AlgoSpec:
    """The registered algorithm ``name``, or a :class:`ZooError` with a did-you-mean."""
    if name in ALGOS:
        return ALGOS[name]
    close = difflib.get_close_matches(name.lower(), ALGOS, n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise ZooError(f"unknown algorithm {name!r}{hint} Known: {', '.join(sorted(ALGOS))}")


# Optuna search spaces live beside the registry; imported here so each line below is complete.
from zoo import samplers  # noqa: E402

NEVER_RANDOM = "it never executes a random action"
register(
    "lsdpg",
    LSDPG,
    sampler=samplers.sample_lsdpg,
    exploration=f"{NEVER_RANDOM}: it evaluates executed neighbour actions instead (neighbours, virtual_weight, "
    "proximal_coef), and explores optimistically with exploration: optimistic (or {optimism: ..., step: ...})",
)
# The cost-aware LSDPG: LSDPG's keywords plus a cost budget, the shield and the multiplier.
register("safe_lsdpg", SafeLSDPG, sampler=samplers.sample_lsdpg, exploration=ALGOS["lsdpg"].exploration)
register(
    "reinforce", REINFORCE, dict_observations=False, off_policy=False, sampler=samplers.sample_reinforce,
    exploration="it samples its Gaussian policy (policy_kwargs: log_std_init)",
)  # fmt: skip
register(
    "dpo", DPO, dict_observations=False, off_policy=False, sampler=samplers.sample_dpo,
    max_obs_dim=MAX_OBSERVATION_DIM,
    exploration=f"{NEVER_RANDOM}: it evaluates executed actions in nearby macrostates instead",
)  # fmt: skip
register(
    "pgpe", PGPE, dict_observations=False, off_policy=False, sampler=samplers.sample_pgpe,
    exploration="it samples policy parameters around its mean (stdev_init)",
)  # fmt: skip
register("ddpg", DDPG, uses_action_noise=True, sampler=samplers.sample_td3)
register("td3", TD3, uses_action_noise=True, sampler=samplers.sample_td3)
# The ablation: TD3 with no noise and no random warm-up (its own hyperparameter file).
register("td3_nonoise", TD3, uses_action_noise=True, sampler=samplers.sample_td3)
# The safe-RL baseline: TD3 with OmniSafe's Lagrangian cost constraint (Box or Dict observations, no HER).
register("td3lag", TD3Lag, uses_action_noise=True, sampler=samplers.sample_td3)
register("sac", SAC, sampler=samplers.sample_sac, exploration="it samples its stochastic policy (ent_coef)")
