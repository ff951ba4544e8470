"""DPO's steps 2–4 without a grid (``values="fitted"``): pessimistic value iteration on the visited states.

Each memory state ``s_j`` is its own abstract state; its actions are the executed actions of its
``n_candidates`` nearest memory states (its own among them), each evaluated at ``s_j`` by DPO's transfer
(a successor box ``ŝ' ± r``). The value is a :class:`~lipsafe.dpo.values.QuadraticValue` refitted after
every backup ``y_j = max_c [r_lo(j, c) + γ min_{box} V̂]`` (fitted value iteration, Ernst et al. 2005;
the pessimistic interval order of IVI, with the box's lower end). A successor box that leaves the box
spanned by the data, or a terminal sample's action moved to another state, reaches the *unknown*: the
lowest value seen, as the grid's unknown macrostate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipsafe.dpo.values import QuadraticValue


@dataclass
class FittedSolution:
    """Per pair ``(j, c)`` the action-value bounds, and the fit's values and residual at the memory states."""

    q_lo: np.ndarray  # (N, C)
    q_up: np.ndarray  # (N, C)
    values: np.ndarray  # (N,) V̂ at the memory states
    residual: float  # ε̂ = max_j |(T V̂)(s_j) − V̂(s_j)|, the Bellman residual of the final fit
    iterations: int


def fitted_value_iteration(
    model: QuadraticValue,
    states: np.ndarray,
    boxes: dict[str, np.ndarray],
    to_sink: np.ndarray,
    to_unknown: np.ndarray,
    gamma: float,
    max_iterations: int,
    tol: float,
) -> FittedSolution:
    """Iterate ``V̂ ← fit(max_c [r_lo + γ V̂_lo(box)])`` from the model's current fit (0 if unfitted), until
    ``V̂`` at the states changes by at most ``tol``.

    :param model: the value model (refitted in place; a previous fit is the starting point).
    :param states: ``(N, d)`` memory states.
    :param boxes: DPO's ``_successor_boxes`` for the ``(N, C)`` pairs.
    :param to_sink: ``(N, C)`` pairs whose successor is the absorbing sink (value 0).
    :param to_unknown: ``(N, C)`` pairs that may leave what the data cover (the lowest value seen).
    """
    values = model(states) if model.linear is not None else np.zeros(len(states))
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - the count is reported
        new_values = model.fit(states, _backup(model, values, boxes, to_sink, to_unknown, gamma)[0].max(axis=1))
        change = float(np.abs(new_values - values).max())
        values = new_values
        if not np.isfinite(change):
            raise FloatingPointError("DPO's fitted value iteration diverged (non-finite values): use values='grid'")
        if change <= tol:
            break
    # The bounds and the Bellman residual ‖T V̂ − V̂‖ of the final fit (not of the one before it).
    q_lo, q_up = _backup(model, values, boxes, to_sink, to_unknown, gamma)
    residual = float(np.abs(q_lo.max(axis=1) - values).max())
    return FittedSolution(q_lo, q_up, values, residual, iterations)


def _backup(
    model: QuadraticValue,
    values: np.ndarray,
    boxes: dict[str, np.ndarray],
    to_sink: np.ndarray,
    to_unknown: np.ndarray,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``q_lo, q_up = r + γ V̂`` over each pair's successor box (0 at the sink, the lowest value in the unknown)."""
    r_lo, r_up = boxes["r_lo"], boxes["r_up"]
    if model.linear is None:  # nothing fitted yet: the successors are worth 0
        succ_lo = succ_up = np.zeros_like(r_lo)
    else:
        succ_lo, succ_up = model.box_bounds(boxes["shifted"], boxes["radius"])
    worst = float(values.min())
    succ_lo = np.where(to_sink, 0.0, np.where(to_unknown, worst, succ_lo))
    succ_up = np.where(to_sink, 0.0, np.where(to_unknown, worst, succ_up))
    return r_lo + gamma * succ_lo, r_up + gamma * succ_up


def data_box(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest box holding the memory's states: the fit is an extrapolation beyond it."""
    return states.min(axis=0), states.max(axis=0)


def leaves_box(shifted: np.ndarray, radius: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Pairs whose successor box reaches outside ``[low, high]``."""
    return ((shifted - radius < low) | (shifted + radius > high)).any(-1)
