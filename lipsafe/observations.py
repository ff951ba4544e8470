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
