"""The interval math of LSDPG as plain torch functions (docs/design.md §5, thesis draft §1.4).

An action ``a_j`` executed in a state ``s_j`` is evaluated at a nearby state ``s_i`` without being
executed there: its value at ``s_i`` lies in an interval whose width grows with the state distance
``δ_ij``. Nothing here holds state; :class:`~lipsafe.LSDPG` supplies the rows
(:class:`QueriedRows`, defined here: the rows these functions read) and one snapshot of the constants per
update.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal, NamedTuple

import torch as th
from torch.nn import functional as F

from lipsafe.common.buffers import Neighbours
from lipsafe.common.observations import flatten
from lipsafe.lipschitz import interval_argmax

IntervalMode = Literal["pessimistic", "optimistic"]
Observation = th.Tensor | dict[str, th.Tensor]
# Factor from stored values to the networks' units, per entry (lipsafe.common.observations.observation_units).
Units = float | dict[str, float]


class QueriedRows(NamedTuple):
    """The sampled transitions whose neighbours were looked up (``n`` rows) and those neighbours ``(n, K)``."""

    observations: Observation
    actions: th.Tensor
    next_observations: Observation
    rewards: th.Tensor
    costs: th.Tensor | None
    neighbours: Neighbours


# ---------------------------------------------------------------- observation tensors (Box or Dict)
def map_obs(fn: Callable[..., th.Tensor], *observations: Observation) -> Observation:
    """Apply ``fn`` to observation tensors, entry by entry for Dict observations."""
    if isinstance(observations[0], dict):
        return {key: fn(*(obs[key] for obs in observations)) for key in observations[0]}
    return fn(*observations)


def merge_neighbours(obs: Observation) -> Observation:
    """``(n, K, *shape)`` neighbour observations as ``(n·K, *shape)`` rows."""
    return map_obs(lambda o: o.reshape(-1, *o.shape[2:]), obs)


def cat_obs(first: Observation, second: Observation) -> Observation:
    """Two batches of observations, one after the other."""
    return map_obs(lambda a, b: th.cat([a, b]), first, second)


def flat_obs(obs: Observation, leading: int) -> th.Tensor:
    """Observations as ``(*leading_shape, d)`` rows (:func:`lipsafe.common.observations.flatten`)."""
    return flatten(obs, leading)


def map_units(fn: Callable[..., th.Tensor], units: Units, *observations: Observation) -> Observation:
    """:func:`map_obs` with each entry's unit as ``fn``'s first argument."""
    if isinstance(observations[0], dict):
        return {
            key: fn(units[key] if isinstance(units, dict) else units, *(obs[key] for obs in observations))
            for key in observations[0]
        }
    return fn(units if not isinstance(units, dict) else 1.0, *observations)


def _is_box(a: th.Tensor) -> bool:
    """Box entries are stored as floats or, for frames, uint8 (SB3 stores MultiBinary as int8, indices as int64)."""
    return a.is_floating_point() or a.dtype == th.uint8


def _entry_gap(unit: float, a: th.Tensor, b: th.Tensor) -> th.Tensor:
    """``a − b`` of one observation entry in SB3's preprocessed metric: Box values times ``unit`` (1/255
    for frames); a Discrete / MultiDiscrete index that differs is one-hot vectors √2 apart; MultiBinary
    bits (int8) 0/1."""
    if a.is_floating_point() and unit == 1.0:
        return a - b
    if _is_box(a):
        return (a.float() - b.float()) * unit
    if a.dtype in (th.int8, th.bool):
        return a.float() - b.float()
    return (a != b).float() * math.sqrt(2.0)


def obs_gap(a: Observation, b: Observation, leading: int, units: Units = 1.0) -> th.Tensor:
    """Per-row difference vectors of two batches of observations in the networks' metric, flattened."""
    return flat_obs(map_units(_entry_gap, units, a, b), leading)


def _transfer(s: th.Tensor, next_j: th.Tensor, obs_j: th.Tensor) -> th.Tensor:
    """``ŝ' = s_i + (s'_j − s_j)``; on a discrete entry (which a usable neighbour shares with ``s_i``)
    this is ``s'_j`` itself, and it is taken as ``s'_j`` everywhere so that unused rows stay valid indices.
    On uint8 frames the sum is taken in floats and clipped to ``[0, 255]``: the true successor frame is
    in that box and clipping is a projection onto it, so it only brings ``ŝ'`` closer."""
    if s.is_floating_point():
        return s + (next_j - obs_j)
    if s.dtype == th.uint8:
        return (s.float() + (next_j.float() - obs_j.float())).clamp(0.0, 255.0)
    return next_j.expand_as(s).clone()


# ---------------------------------------------------------------- virtual transitions
class VirtualTransitions(NamedTuple):
    """One row per (queried transition ``i``, neighbour ``j``); their interval: :func:`virtual_interval`."""

    observations: Observation  # s_i
    actions: th.Tensor  # a_j, scaled to [-1, 1]
    next_observations: Observation  # ŝ' = s_i + (s'_j − s_j)
    rewards: th.Tensor  # r_j, (rows, 1)
    dones: th.Tensor  # done_j (time-limit truncation is not termination), (rows, 1)
    distances: th.Tensor  # δ_ij in the buffer's metric, 0 where unused, (rows, 1)
    use: th.Tensor  # 1.0 where the neighbour exists and δ_ij <= neighbour_radius, (rows, 1)
    costs: th.Tensor | None = None  # c_j, (rows, 1), when the buffer stores costs


def usable_neighbours(neighbours: Neighbours, radius: float) -> th.Tensor:
    """``(n, K)``: the neighbour exists and ``δ_ij ≤ radius``."""
    return neighbours.mask & (neighbours.distances <= radius)


def virtual_transitions(queried: QueriedRows, radius: float) -> VirtualTransitions:
    """``(s_i, a_j, r_j, ŝ' = s_i + (s'_j − s_j), done_j)`` for each neighbour ``j`` of each queried ``i``.

    The displacement ``s'_j − s_j`` observed after ``a_j`` is transferred to ``s_i`` (design §5). Rows are
    flattened to ``n · K``; a row is used (``use = 1``) when its neighbour exists and ``δ_ij ≤ radius``.
    """
    near = queried.neighbours
    n, k = near.mask.shape
    rows = n * k
    use = usable_neighbours(near, radius)
    distances = th.where(use, near.distances, th.zeros_like(near.distances))
    obs_i = map_obs(lambda o: o.unsqueeze(1).expand(-1, k, *o.shape[1:]), queried.observations)
    return VirtualTransitions(
        observations=map_obs(lambda o: o.reshape(rows, *o.shape[2:]), obs_i),
        actions=near.actions.reshape(rows, -1),
        next_observations=map_obs(
            lambda s, s2j, sj: _transfer(s, s2j, sj).reshape(rows, *s.shape[2:]),
            obs_i,
            near.next_observations,
            near.observations,
        ),
        rewards=near.rewards.reshape(rows, 1),
        dones=near.dones.reshape(rows, 1),
        distances=distances.reshape(rows, 1),
        use=use.reshape(rows, 1).float(),
        costs=None if near.costs is None else near.costs.reshape(rows, 1),
    )


def virtual_interval(
    virtual: VirtualTransitions,
    next_values: th.Tensor,
    gamma: float,
    lipschitz_reward: float,
    lipschitz_value: float,
    lipschitz_delta: float,
) -> tuple[th.Tensor, th.Tensor]:
    """Lipschitz interval ``[lower, upper]`` of the value of ``a_j`` at ``s_i`` (design §5).

    ``y = (r_j ∓ L_R δ) + γ (1 − done_j)(V'(ŝ') ∓ L_V L_Δs δ)``: ``−`` gives the pessimistic (lower) end,
    ``+`` the optimistic (upper) one. ``L_V = L_Q (1 + L_π)`` bounds how fast the next state's value can
    change, and ``L_Δs`` how far the transferred successor ``ŝ'`` can be from the true one.

    :param next_values: ``V'(ŝ') = min_k Q'_k(ŝ', μ'(ŝ') + ε)``, shape ``(rows, 1)``.
    """
    continuing = gamma * (1.0 - virtual.dones)
    centre = virtual.rewards + continuing * next_values
    half_width = (lipschitz_reward + continuing * lipschitz_value * lipschitz_delta) * virtual.distances
    return centre - half_width, centre + half_width


def virtual_errors(
    q_values: th.Tensor, lower: th.Tensor, upper: th.Tensor, loss: Literal["interval", "target"], mode: IntervalMode
) -> th.Tensor:
    """Squared errors of the critic on virtual transitions.

    ``loss="interval"``: the interval is a constraint, ``Q(s_i, a_j) ∈ [lower, upper]``, and only its
    violation is penalised (``relu(lower − Q)² + relu(Q − upper)²``), so a wide interval never drags the
    critic toward a loose bound. ``"target"``: regression on the end of the interval chosen by ``mode``,
    the design's literal form (its bias compounds through bootstrapping).
    """
    if loss == "interval":
        return F.relu(lower - q_values) ** 2 + F.relu(q_values - upper) ** 2
    target = lower if mode == "pessimistic" else upper
    return (q_values - target) ** 2


def best_neighbour_actions(
    own_actions: th.Tensor,
    own_q: th.Tensor,
    neighbour_actions: th.Tensor,
    neighbour_q: th.Tensor,
    distances: th.Tensor,
    use: th.Tensor,
    lipschitz_q: float,
    mode: IntervalMode,
) -> th.Tensor:
    """``a*_i``: the best of ``μ(s_i)`` (a point interval at ``Q₁(s_i, μ(s_i))``) and the usable neighbour
    actions ``a_j`` (intervals ``Q₁(s_j, a_j) ± L_Q δ_ij``) under ``mode``'s interval ordering (design §5).

    Shapes: ``own_actions`` ``(n, A)``, ``own_q`` ``(n, 1)``, ``neighbour_actions`` ``(n, K, A)``,
    ``neighbour_q``, ``distances``, ``use`` ``(n, K)``. Returns ``(n, A)``.
    """
    width = lipschitz_q * th.where(use, distances, th.zeros_like(neighbour_q))
    never = th.full_like(neighbour_q, -float("inf"))
    lower = th.cat([own_q, th.where(use, neighbour_q - width, never)], dim=1)
    upper = th.cat([own_q, th.where(use, neighbour_q + width, never)], dim=1)
    best = interval_argmax(lower, upper, order=mode)  # 0: keep μ(s_i)
    candidates = th.cat([own_actions.unsqueeze(1), neighbour_actions], dim=1)
    return candidates[th.arange(len(candidates), device=candidates.device), best]


class NeighbourRatios(NamedTuple):
    """Observed ``|Δ| / d_SA`` over usable neighbour pairs (flat tensors), for the online estimates."""

    reward: th.Tensor
    delta: th.Tensor
    q: th.Tensor
    d_sa: th.Tensor  # (n, K), d_SA((s_i, a_i), (s_j, a_j)) with δ_ij = 0 where unused
    use: th.Tensor  # (n, K)


def neighbour_ratios(
    queried: QueriedRows, radius: float, q_i: th.Tensor, q_j: th.Tensor, units: Units = 1.0
) -> NeighbourRatios:
    """Lipschitz ratios of the reward, the displacement ``s' − s`` and the critic between each queried
    transition ``i`` and its usable neighbours ``j``, under ``d_SA = δ_ij + ‖a_i − a_j‖`` (``units``:
    :func:`~lipsafe.common.observations.observation_units`)."""
    near = queried.neighbours
    use = usable_neighbours(near, radius)
    delta = th.where(use, near.distances, th.zeros_like(near.distances))
    d_sa = delta + th.linalg.vector_norm(near.actions - queried.actions.unsqueeze(1), dim=-1)
    paired = use & (d_sa > 0)
    obs_i = map_obs(lambda o: o.unsqueeze(1), queried.observations)
    next_i = map_obs(lambda o: o.unsqueeze(1), queried.next_observations)

    def transfer_error(unit: float, s: th.Tensor, s2: th.Tensor, sj: th.Tensor, s2j: th.Tensor) -> th.Tensor:
        # ‖s'_i − ŝ'‖ entry by entry: (s'_i − s_i) − (s'_j − s_j) on Box entries, s'_i vs s'_j on discrete ones.
        if s.is_floating_point() and unit == 1.0:
            return (s2 - s) - (s2j - sj)
        if _is_box(s):
            return ((s2.float() - s.float()) - (s2j.float() - sj.float())) * unit
        return _entry_gap(unit, s2.expand_as(s2j), s2j)

    errors = map_units(transfer_error, units, obs_i, next_i, near.observations, near.next_observations)
    reward_gap = (queried.rewards - near.rewards).abs()
    return NeighbourRatios(
        reward=(reward_gap / d_sa)[paired],
        delta=(th.linalg.vector_norm(flat_obs(errors, 2), dim=-1) / d_sa)[paired],
        q=((q_i - q_j).abs() / d_sa)[paired],
        d_sa=d_sa,
        use=use,
    )
