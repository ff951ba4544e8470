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
from stable_baselines3.common.preprocessing import (
    get_flattened_obs_dim,
    is_image_space,
    is_image_space_channels_first,
    preprocess_obs,
)

# Values per image entry in a neighbour key, at most (see image_pool): the index's KD-trees take up to
# 127 dimensions and prune best far below that.
IMAGE_KEY_VALUES = 64

# Keys wider than this do not fit the index's KD-trees (pykdtree's limit).
MAX_KEY_DIM = 127
# Values of a wide vector entry's key when the whole key would not fit (see key_reductions).
VECTOR_KEY_VALUES = 64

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


def is_image(space: spaces.Space) -> bool:
    """A Box SB3 treats as an image (uint8, bounds 0..255, three dimensions) and divides by 255."""
    return isinstance(space, spaces.Box) and is_image_space(space, check_channels=False)


def features(space: spaces.Space, observations: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """A batch of stored observations of one (non-Dict) space in SB3's preprocessed form (what the
    networks see with SB3's default ``normalize_images=True``: one-hot for Discrete / MultiDiscrete, 0/1
    floats for MultiBinary, images divided by 255, other Box values unchanged), flattened to
    ``(B, feature_size(space))`` rows of ``dtype``."""
    if is_image(space):
        rows = np.asarray(observations).reshape(len(observations), -1)
        # Division in the target dtype: in float32 it rounds every k / 255 exactly as float64 then a cast
        # does (tests/test_images.py checks all 256), so stored and queried frames agree to the bit.
        return rows.astype(dtype, copy=False) / dtype(255.0)
    if isinstance(space, spaces.Box):
        return np.asarray(observations, dtype=dtype).reshape(len(observations), -1)
    tensor = th.as_tensor(np.asarray(observations)).reshape(len(observations), *space.shape)
    if isinstance(space, spaces.Discrete):
        tensor = tensor.reshape(len(observations))
    encoded = preprocess_obs(tensor, space, normalize_images=False)
    return encoded.reshape(len(observations), -1).numpy().astype(dtype, copy=False)


def observation_units(space: spaces.Space) -> float | dict[str, float]:
    """Factor from stored values to the networks' units per entry: ``1/255`` for image entries (SB3's
    ``normalize_images``), 1 otherwise; a dict for Dict spaces."""
    if isinstance(space, spaces.Dict):
        return {key: 1.0 / 255.0 if is_image(sub) else 1.0 for key, sub in space.spaces.items()}
    return 1.0 / 255.0 if is_image(space) else 1.0


def image_pool(space: spaces.Space) -> int | None:
    """The side ``f`` of the square blocks an image entry's neighbour key averages (the smallest that
    leaves at most ``IMAGE_KEY_VALUES`` block averages over all channels), ``None`` for entries that
    are not images.

    The key of a frame ``x`` is ``f · P_f(x)``, ``P_f`` the average over ``f × f`` blocks (rows and
    columns past the last whole block dropped). It never exceeds the true distance:
    ``f · ‖P_f x − P_f y‖ ≤ ‖x − y‖`` (Cauchy-Schwarz in each block), which is what lets the neighbour
    index search the small keys and re-rank candidates on whole frames (``RingNeighbourIndex.query``).
    """
    if not is_image(space):
        return None
    channels, height, width = _image_dims(space)
    pool = 1
    while channels * (height // pool) * (width // pool) > IMAGE_KEY_VALUES:
        pool += 1
    return pool


def _image_dims(space: spaces.Box) -> tuple[int, int, int]:
    """``(channels, height, width)`` of an image space, channels first or last (SB3's heuristic)."""
    shape = space.shape
    return (shape[0], shape[1], shape[2]) if is_image_space_channels_first(space) else (shape[2], shape[0], shape[1])


def key_size(space: spaces.Space) -> int:
    """Length of an entry's neighbour key: :func:`feature_size`, or the down-sampled frame's for images."""
    pool = image_pool(space)
    if pool is None:
        return feature_size(space)
    channels, height, width = _image_dims(space)
    return channels * (height // pool) * (width // pool)


def image_key(space: spaces.Box, rows: np.ndarray) -> np.ndarray:
    """``(B, feature_size)`` feature rows of an image entry as ``(B, key_size)`` keys ``f · P_f(x)``."""
    pool = image_pool(space)
    channels, height, width = _image_dims(space)
    frames = rows.reshape(len(rows), *space.shape)
    if not is_image_space_channels_first(space):
        frames = np.moveaxis(frames, -1, 1)
    h, w = height // pool, width // pool
    frames = frames[:, :, : h * pool, : w * pool].reshape(len(rows), channels, h, pool, w, pool)
    return frames.mean(axis=(3, 5)).reshape(len(rows), -1) * pool


def observation_features(space: spaces.Space, observation: np.ndarray | dict[str, np.ndarray], n: int) -> np.ndarray:
    """``n`` observations of ``space`` as ``(n, d)`` float64 rows in SB3's preprocessed form
    (:func:`features`; Dict: entries in sorted key order)."""
    if isinstance(space, spaces.Dict):
        return np.concatenate(
            [features(space[key], np.asarray(observation[key]).reshape(n, -1)) for key in sorted(space.spaces)], axis=1
        )
    return features(space, np.asarray(observation).reshape(n, -1))


def group_key(rows: np.ndarray, n_groups: int = VECTOR_KEY_VALUES) -> np.ndarray:
    """``(B, d)`` rows as ``(B, n_groups)`` keys: consecutive coordinates split into ``n_groups`` groups,
    each key value ``Σ_{i∈g} x_i / √|g|``. Its rows are orthonormal, so the key distance never exceeds
    the distance of the rows (a projection), as for :func:`image_key`."""
    groups = np.array_split(np.arange(rows.shape[1]), n_groups)
    return np.stack([rows[:, g].sum(axis=1) / np.sqrt(len(g)) for g in groups], axis=1)


def key_reductions(parts: list[spaces.Space]) -> tuple[list[Any] | None, list[int]]:
    """How each entry's features become its neighbour key: ``None`` (as they are), or a function of the
    entry's feature rows returning lower-bound keys — image entries always (:func:`image_key`); wide Box
    entries (over ``VECTOR_KEY_VALUES`` values) only when the whole key would exceed ``MAX_KEY_DIM``
    (:func:`group_key`: keys at or under the limit stay exact). Returns the functions (``None`` when no
    entry is reduced) and the key sizes per entry; a key that still does not fit is a ``ValueError``."""
    reducers: list[Any] = [None] * len(parts)
    sizes = [feature_size(space) for space in parts]
    for i, space in enumerate(parts):
        if image_pool(space) is not None:
            reducers[i] = lambda rows, space=space: image_key(space, rows)
            sizes[i] = key_size(space)
    if sum(sizes) > MAX_KEY_DIM:
        for i, space in enumerate(parts):
            if reducers[i] is None and isinstance(space, spaces.Box) and sizes[i] > VECTOR_KEY_VALUES:
                reducers[i] = group_key
                sizes[i] = VECTOR_KEY_VALUES
    if sum(sizes) > MAX_KEY_DIM:
        raise ValueError(
            f"the neighbour key needs {sum(sizes)} dimensions (at most {MAX_KEY_DIM}): the discrete entries' "
            "one-hot encodings are too wide; encode them as a Box (e.g. an embedding wrapper) or drop entries"
        )
    return (reducers if any(r is not None for r in reducers) else None), sizes
