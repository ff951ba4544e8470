"""One flattening of observations, for every place that measures distances between them.

A Box observation is flattened as it is; a Dict observation is the concatenation of its flattened
entries in **sorted key order** — the order SB3's ``CombinedExtractor`` uses, so that the distances
lipsafe measures (neighbour search, out-of-support distance, empirical Lipschitz ratios) are taken on
the vector the networks see. Works on numpy arrays and torch tensors alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_flattened_obs_dim, preprocess_obs

# Factor on the one-hot / binary part of a key: a neighbour whose discrete parts differ is at distance
# >= DISCRETE_MATCH, beyond any neighbour radius, and the neighbour buffers mask it (see buffers.py).
DISCRETE_MATCH = 1.0e6


def flatten_observation(observation: np.ndarray | dict[str, np.ndarray], n_envs: int) -> np.ndarray:
    """Observations (or any per-environment values) of ``n_envs`` environments as a ``(n_envs, d)``
    float64 array (Dict: keys sorted)."""

    def rows(value: np.ndarray) -> np.ndarray:
        return np.asarray(value, dtype=np.float64).reshape(n_envs, -1)

    if isinstance(observation, dict):
        return flatten({key: rows(value) for key, value in observation.items()})
    return flatten(rows(observation))


def flatten(observation: Any, leading: int = 1) -> Any:
    """Observations as ``(*leading_shape, d)`` rows: the first ``leading`` dimensions are kept."""
    if isinstance(observation, dict):
        parts = [flatten(observation[key], leading) for key in sorted(observation)]
        return th.cat(parts, dim=-1) if isinstance(parts[0], th.Tensor) else np.concatenate(parts, axis=-1)
    return observation.reshape(*observation.shape[:leading], -1)


def is_discrete(space: spaces.Space) -> bool:
    """Discrete, MultiDiscrete and MultiBinary spaces (SB3 one-hot / float-encodes them)."""
    return isinstance(space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary))


def feature_size(space: spaces.Space) -> int:
    """Length of a flattened observation in SB3's preprocessed form (one-hot for Discrete)."""
    return int(get_flattened_obs_dim(space))


def features(space: spaces.Space, observations: np.ndarray) -> np.ndarray:
    """A batch of stored observations of one (non-Dict) space in SB3's preprocessed form (what the
    networks see: one-hot for Discrete / MultiDiscrete, 0/1 floats for MultiBinary, Box values
    unchanged, images not divided), flattened to ``(B, feature_size(space))`` float64 rows."""
    if isinstance(space, spaces.Box):
        return np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
    tensor = th.as_tensor(np.asarray(observations)).reshape(len(observations), *space.shape)
    if isinstance(space, spaces.Discrete):
        tensor = tensor.reshape(len(observations))
    encoded = preprocess_obs(tensor, space, normalize_images=False)
    return encoded.reshape(len(observations), -1).double().numpy()


def observation_features(space: spaces.Space, observation: np.ndarray | dict[str, np.ndarray], n: int) -> np.ndarray:
    """``n`` observations of ``space`` as ``(n, d)`` float64 rows in SB3's preprocessed form
    (:func:`features`; Dict: entries in sorted key order)."""
    if isinstance(space, spaces.Dict):
        return np.concatenate(
            [features(space[key], np.asarray(observation[key]).reshape(n, -1)) for key in sorted(space.spaces)], axis=1
        )
    return features(space, np.asarray(observation).reshape(n, -1))
