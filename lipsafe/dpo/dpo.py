"""DPO: deterministic policy optimisation through a bounded-parameter abstraction (docs/design.md §4; thesis §1.4).

Why this module is long: one iteration's five steps (sampling, abstraction, transfer, pessimistic IVI,
projection) are methods of the algorithm class, kept in the order the design lists them; the grid is
:mod:`lipsafe.dpo.abstraction` and IVI is :mod:`lipsafe.tabular`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from lipsafe.common.episodic import EpisodicAlgorithm, observations_tensor
from lipsafe.common.validation import check_int
from lipsafe.dpo.abstraction import GridAbstraction
from lipsafe.dpo.fitted import data_box, fitted_value_iteration, leaves_box
from lipsafe.dpo.regression import DisplacementModel
from lipsafe.dpo.values import QuadraticValue
from lipsafe.lipschitz import interval_argmax
from lipsafe.policies import DeterministicPolicy, LinearPolicy, RBFPolicy
from lipsafe.tabular import BoundedMDP, extremal_expectation, interval_value_iteration

# The grid grows as bins^d (and the bounded-parameter MDP with it): past these, memory runs out long
# before anything is learned.
MAX_OBSERVATION_DIM = 4
MAX_CELLS = 1_000_000


class DPO(EpisodicAlgorithm):
    """DPO: learn a linear or RBF policy while executing it deterministically (docs/design.md §4; thesis draft §1.4).

    Each iteration:

    1. runs the policy for ``n_episodes`` without noise (``safety/random_actions`` stays 0);
    2. groups the samples kept in memory by the cell of a regular grid over the clip box (macrostates);
    3. evaluates each executed action ``a_k`` at other visited states ``s_j`` of its macrostate by shifting
       its displacement, ``ŝ' = s_j + (s'_k − s_k)``, within the box ``± L_Δs ‖s_j − s_k‖`` (or, with a
       matrix ``L_Δs``, ``± L_Δs |s_j − s_k|`` per coordinate); the box is interpolated onto the centres
       of visited cells, which bounds the transition probabilities, ``[p_lo, p_up]``. A box reaching an
       unvisited cell or beyond the clip box may lead to the *unknown* macrostate; a terminal sample's
       action, moved to another state, leads there surely (whether that episode would also have ended
       is unknown: a putt that holes from one distance overshoots from a shorter one);
    4. solves this bounded-parameter MDP, whose actions are exactly the executed ones, by pessimistic
       Interval Value Iteration (plain value iteration when the intervals are points); the unknown
       macrostate takes the minimum value seen (unexplored = assumed bad);
    5. at each new state, evaluates every action of its macrostate one step ahead on these values and
       takes as target its own action if that is optimal under the pessimistic order, else the
       nearest optimal one; regresses the policy onto the targets with an L1 proximal term
       ``λ ‖θ − θ_old‖₁``.

    Two choices go beyond the thesis draft, each because the plain version failed here: values
    interpolated between cell centres (piecewise-constant values make the cheapest action that stays in
    its cell look best) and targets chosen per state (one best action per macrostate pulls the policy
    toward a piecewise-constant one and shrinks a linear gain).

    Step 3 has two forms (``transfer``). ``"displacement"`` (the default; the thesis draft's) shifts the
    observed displacement as above; it assumes the displacement does not depend on the state, and
    with one deterministic linear policy the data cannot separate an action's effect from the drift
    ``(A − I)s``. ``"estimated"`` fits a ridge least-squares model ``Δ̂(s, a)`` of the displacement
    on the memory (:class:`~lipsafe.dpo.regression.DisplacementModel`, monomials up to
    ``regression_degree``) and evaluates it where the action is evaluated, ``ŝ' = s_j + Δ̂(s_j, a_k)``,
    within ``± (L_Δs ‖s_j − s_k‖ + ε̂)`` per coordinate, ``ε̂`` the regression's residual bound on the
    memory (``residual_quantile``; 1: the maximum) and ``L_Δs`` now a bound on how fast the *model's
    error* changes with the state (0 when the model class contains the dynamics); at ``s_j = s_k``
    the observed successor itself. The thesis code fits the same features (``1, s, a, s·a, s², a²``)
    but transfers ``s_j + Δ̂(s_k, a_k)``, the model at the *executed* state, with the Lipschitz box;
    evaluating the model at ``s_j`` and adding the residual bound is ours. What either transfer reaches
    on the linear-quadratic tasks: docs/results.md (``benchmarks/dpo_linear.py``).

    :param policy: ``"LinearPolicy"``, ``"RBFPolicy"`` or a :class:`~lipsafe.policies.DeterministicPolicy`.
    :param env: the environment (1-D Box observations and actions, one env) or its id.
    :param n_episodes: deterministic episodes per iteration.
    :param gamma: discount factor of the abstract MDP.
    :param bins: grid cells per observation dimension (an int or one per dimension).
    :param clip_low: lower corner of the grid (default: the observation bounds, which must be finite).
    :param clip_high: upper corner of the grid.
    :param sink: send terminal transitions to an absorbing sink macrostate of value 0.
    :param lipschitz_delta: ``L_Δs`` of the displacement transfer (0: point estimates): a number, or a
        ``(d, d)`` matrix of per-coordinate bounds ``|∂(s' − s)_r / ∂s_c|`` (``|A − I|`` for ``s' = As + Ba``).
        With ``transfer="estimated"``: the bound on the model error's change with the state.
    :param transfer: ``"displacement"`` or ``"estimated"`` (step 3 above).
    :param values: ``"grid"`` (steps 2–4 above, the thesis's) or ``"fitted"``: every memory state is its own
        abstract state, evaluating the executed actions of its ``n_candidates`` nearest memory states, and a
        quadratic value ``V̂(s) = c + bᵀs + sᵀMs`` is fitted on them by pessimistic value iteration
        (:mod:`lipsafe.dpo.fitted`); no grid, so no clip box and no dimension limit. Its interval
        ``V̂ ± ε̂ / (1 − γ)`` (``ε̂`` the Bellman residual on the memory) is a bound where the value is
        quadratic in the state (linear-quadratic tasks). Ours (docs/design.md §4).
    :param n_candidates: with ``values="fitted"``, the nearest memory states whose actions each state evaluates.
    :param value_ridge: with ``values="fitted"``, the L2 penalty (per sample) of the value's fit.
    :param leverage_factor: with ``transfer="estimated"``, a pair whose query ``φ(s_j, a_k)`` has a leverage
        above this many times the memory's largest is an extrapolation of the model and leads to the
        unknown (``inf``: trust the model everywhere). Data of one deterministic linear policy lie on
        ``a = θs``, where the model cannot tell the action's effect from the state's.
    :param regression_degree: degree of the monomials of the estimated displacement model.
    :param regression_ridge: its L2 penalty (per sample).
    :param residual_quantile: quantile of its absolute residuals on the memory taken as ``ε̂``.
    :param lipschitz_reward: ``L_R``: a transferred reward lies in ``r_k ± L_R ‖s_j − s_k‖``.
    :param reward_function: optional known reward ``f(states, actions, next_states) -> rewards`` (rows), used
        instead of the ``L_R`` interval at the states where an action is evaluated. Not saved with the
        model: pass it again to ``load`` (``DPO.load(path, reward_function=f)``).
    :param buffer_size: samples kept in memory (FIFO) to build the abstraction.
    :param max_eval_states: at most this many states ``s_j`` per macrostate evaluate each action.
    :param max_actions_per_state: a macrostate's actions are its most recent executed actions, at most this
        many (the abstract MDP's arrays grow with states² × actions).
    :param learning_rate: Adam step size of the projection.
    :param projection_steps: gradient steps of the projection per iteration.
    :param proximal_coef: ``λ`` of the L1 proximal term.
    :param value_iterations: cap on (interval) value iteration sweeps.
    :param stats_window_size: episodes averaged by the rollout logger.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: keyword arguments of the policy (e.g. ``initial_gain``).
    :param verbose: 0 silent, 1 info.
    :param seed: seed of the random generators.
    :param device: torch device.
    :param _init_setup_model: build the policy at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"LinearPolicy": LinearPolicy, "RBFPolicy": RBFPolicy}
    policy: DeterministicPolicy

    def __init__(
        self,
        policy: str | type[DeterministicPolicy],
        env: GymEnv | str,
        n_episodes: int = 5,
        gamma: float = 0.99,
        bins: int | Sequence[int] = 10,
        clip_low: Sequence[float] | None = None,
        clip_high: Sequence[float] | None = None,
        sink: bool = True,
        lipschitz_delta: float = 0.0,
        transfer: Literal["displacement", "estimated"] = "displacement",
        values: Literal["grid", "fitted"] = "grid",
        n_candidates: int = 128,
        value_ridge: float = 1e-8,
        regression_degree: int = 1,
        regression_ridge: float = 1e-6,
        residual_quantile: float = 1.0,
        leverage_factor: float = 10.0,
        lipschitz_reward: float = 0.0,
        reward_function: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
        buffer_size: int = 2_000,
        max_eval_states: int = 20,
        max_actions_per_state: int = 128,
        learning_rate: float = 0.01,
        projection_steps: int = 100,
        proximal_coef: float = 1e-3,
        value_iterations: int = 2_000,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ):
        for name, value in (("lipschitz_delta", lipschitz_delta), ("lipschitz_reward", lipschitz_reward)):
            if not np.all(np.asarray(value) >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        if transfer not in ("displacement", "estimated"):
            raise ValueError(f"transfer must be 'displacement' or 'estimated', got {transfer!r}")
        if not leverage_factor > 0:
            raise ValueError(f"leverage_factor must be > 0 (inf: trust the model everywhere), got {leverage_factor!r}")
        if values not in ("grid", "fitted"):
            raise ValueError(f"values must be 'grid' or 'fitted', got {values!r}")
        self.transfer, self.values = transfer, values
        self.value_model = QuadraticValue(value_ridge)
        self.value_residual = 0.0  # ε̂ of the last fitted value iteration (values="fitted")
        self.displacement_model = DisplacementModel(regression_degree, regression_ridge, residual_quantile)
        for name, value in (
            ("n_episodes", n_episodes),
            ("buffer_size", buffer_size),
            ("max_eval_states", max_eval_states),
            ("max_actions_per_state", max_actions_per_state),
            ("n_candidates", n_candidates),
        ):
            check_int(name, value, 1)
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self.n_episodes, self.gamma, self.bins, self.sink = n_episodes, float(gamma), bins, sink
        self.clip_low, self.clip_high = clip_low, clip_high
        self.lipschitz_delta = lipschitz_delta if np.ndim(lipschitz_delta) else float(lipschitz_delta)
        self.lipschitz_reward = float(lipschitz_reward)
        self.leverage_factor = float(leverage_factor)
        self.reward_function = reward_function
        self.buffer_size, self.max_eval_states = buffer_size, max_eval_states
        self.max_actions_per_state, self.n_candidates = max_actions_per_state, n_candidates
        self.projection_steps, self.proximal_coef = projection_steps, float(proximal_coef)
        self.value_iterations = value_iterations
        self.random_actions = 0  # DPO never draws an action at random
        self.changed_targets = 0.0  # fraction of the last iteration's targets that differ from the executed action
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        dim = int(np.prod(self.observation_space.shape))
        self.grid = self._build_grid(dim) if self.values == "grid" else None  # fitted values need no grid
        if self.lipschitz_delta_matrix is not None and self.lipschitz_delta_matrix.shape != (dim, dim):
            raise ValueError(
                f"a matrix lipschitz_delta must be ({dim}, {dim}), "
                f"one bound per (next-state, state) coordinate; got shape {self.lipschitz_delta_matrix.shape}"
            )
        # A loaded model keeps its memory and generator (saved with it); a new one starts empty.
        self.memory: dict[str, np.ndarray] = getattr(self, "memory", {})
        self.rng = getattr(self, "rng", None) or np.random.default_rng(self.seed)

    def _build_grid(self, dim: int) -> GridAbstraction:
        low = self.observation_space.low if self.clip_low is None else self.clip_low
        high = self.observation_space.high if self.clip_high is None else self.clip_high
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                "the observation space is unbounded: give DPO a clip box, clip_low= and clip_high= (the region "
                "the grid of macrostates covers; states outside are clipped into its border cells), or values='fitted'"
            )
        if dim > MAX_OBSERVATION_DIM:
            raise ValueError(
                f"DPO abstracts the state space with a grid, which grows as bins^d: {dim}-dimensional "
                f"observations exceed its limit of {MAX_OBSERVATION_DIM}; use values='fitted' or LSDPG (no grid)"
            )
        grid = GridAbstraction(low, high, self.bins)
        if grid.n_cells > MAX_CELLS:
            raise ValueError(
                f"DPO's grid would have {grid.n_cells:,} cells (bins per dimension {grid.bins.tolist()}), "
                f"more than {MAX_CELLS:,}: give fewer bins"
            )
        return grid

    def _excluded_save_params(self) -> list[str]:
        # A reward function is often a bound method of the env: saving it would pickle the env.
        return [*super()._excluded_save_params(), "reward_function"]

    @property
    def lipschitz_delta_matrix(self) -> np.ndarray | None:
        """``L_Δs`` as a per-coordinate matrix, or ``None`` for a single number."""
        return None if np.ndim(self.lipschitz_delta) == 0 else np.asarray(self.lipschitz_delta, dtype=np.float64)

    # ------------------------------------------------------------------ acting and memory
    def _act(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with th.no_grad():
            actions = self.policy.mean_actions(observations_tensor(observations, self.device)).cpu().numpy()
        clipped = np.clip(actions, self.action_space.low, self.action_space.high)
        return clipped, clipped  # the executed (clipped) action is the one evaluated elsewhere

    def _remember(self, episodes: list) -> np.ndarray:
        """Append the episodes' samples to the FIFO memory; return the indices of the new ones."""
        new = {
            "obs": np.concatenate([np.stack(e.observations) for e in episodes]).astype(np.float64),
            "actions": np.concatenate([np.stack(e.actions) for e in episodes]).astype(np.float64),
            "rewards": np.concatenate([np.asarray(e.rewards) for e in episodes]),
            "next_obs": np.concatenate([np.stack(e.next_observations) for e in episodes]).astype(np.float64),
            "terminated": np.concatenate([np.asarray(e.terminated) for e in episodes]),
        }
        n_new = len(new["rewards"])
        for key, value in new.items():
            self.memory[key] = value if key not in self.memory else np.concatenate([self.memory[key], value])
            self.memory[key] = self.memory[key][-self.buffer_size :]
        total = len(self.memory["rewards"])
        return np.arange(max(total - n_new, 0), total)

    # ------------------------------------------------------------------ abstraction
    def _successor_boxes(self, at: np.ndarray, of: np.ndarray) -> dict[str, np.ndarray]:
        """The executed action of sample ``of`` evaluated at state ``at``: reward bounds and successor box.

        :return: ``r_lo, r_up, gaps`` (pair shape), ``shifted, radius`` (pair shape + state axis): the
            successor ``ŝ'`` and the per-coordinate half-width of its box.
        """
        obs, next_obs, actions = self.memory["obs"], self.memory["next_obs"], self.memory["actions"]
        offsets = obs[at] - obs[of]
        gaps = np.linalg.norm(offsets, axis=-1)
        model = self.displacement_model
        if self.transfer == "estimated":  # the model where the action is evaluated; the data where it was executed
            displacement, leverage = model.predict_and_leverage(obs[at], actions[of])
            shifted = np.where((gaps > 0)[..., None], obs[at] + displacement, next_obs[of])
        else:
            shifted = obs[at] + (next_obs[of] - obs[of])
        if self.reward_function is not None:
            known = self.reward_function(
                obs[at].reshape(-1, obs.shape[1]),
                actions[of].reshape(-1, actions.shape[1]),
                shifted.reshape(-1, obs.shape[1]),
            )
            r_lo = r_up = np.asarray(known, dtype=np.float64).reshape(gaps.shape)
        else:
            r_lo = self.memory["rewards"][of] - self.lipschitz_reward * gaps
            r_up = self.memory["rewards"][of] + self.lipschitz_reward * gaps
        matrix = self.lipschitz_delta_matrix
        if matrix is None:
            radius = np.broadcast_to((self.lipschitz_delta * gaps)[..., None], shifted.shape)
        else:  # per coordinate: |Δ(s' − s)_r| ≤ Σ_c L[r, c] |Δs_c|
            radius = np.abs(offsets) @ matrix.T
        untrusted = np.zeros(gaps.shape, bool)
        if self.transfer == "estimated":  # the model's error on the memory, where it is used
            radius = radius + np.where((gaps > 0)[..., None], model.residual_bound, 0.0)
            # Beyond the data's span the model extrapolates: its residual bound does not hold there.
            untrusted = (gaps > 0) & (leverage > self.leverage_factor * model.max_leverage)
        return {"r_lo": r_lo, "r_up": r_up, "gaps": gaps, "shifted": shifted, "radius": radius, "untrusted": untrusted}

    def _transfer(self, at: np.ndarray, of: np.ndarray) -> dict[str, np.ndarray]:
        """Step 3 for pairs of memory indices: the executed action of sample ``of`` evaluated at state ``at``.

        The successor is the shifted state ``ŝ' = s_at + (s'_of − s_of)`` with the box ``± L_Δs ‖s_at − s_of‖``
        per coordinate, interpolated onto the centres of visited cells (renormalised over them): a box
        that reaches an unvisited cell or leaves the clip box may land in the unknown macrostate, one
        wholly outside surely does; so does a terminal sample's action at any other state.
        The reward is the known ``reward_function`` at ``(s_at, a_of)``, else ``r_of ± L_R ‖s_at − s_of‖``.
        A terminal sample goes to the sink with probability 1 (when ``sink``).

        :return: ``r_lo, r_up`` (pair shape) and ``successors, p_lo, p_up`` (pair shape + one axis).
        """
        box = self._successor_boxes(at, of)
        r_lo, r_up, gaps, shifted, radius = (box[k] for k in ("r_lo", "r_up", "gaps", "shifted", "radius"))
        unknown, sink = self._n_visited, self._n_visited + 1
        lower_box, upper_box = shifted - radius, shifted + radius
        cells, w_lo, w_up = self.grid.interpolation(lower_box, upper_box)
        abstract = self._abstract_of_cell[cells]
        known_centre = abstract != unknown
        w_lo, w_up = w_lo * known_centre, w_up * known_centre
        touched, real = self.grid.box_cells(lower_box, upper_box)
        outside = (self._abstract_of_cell[touched] == unknown) & real
        may_leave, must_leave = outside.any(-1, keepdims=True), (outside | ~real).all(-1, keepdims=True)
        # Beyond the clip box is beyond anything the grid can tell apart: unexplored too.
        may_leave |= leaves_box(shifted, radius, self.grid.low, self.grid.high)[..., None]
        must_leave |= ((upper_box < self.grid.low) | (lower_box > self.grid.high)).any(-1, keepdims=True)
        # Whether the episode would also have ended at another state is unknown (reaching the hole from
        # one distance is overshooting it from a shorter one): a terminal sample transfers nowhere.
        ended = ((self.memory["terminated"][of] & (gaps > 0)) | box["untrusted"])[..., None]
        may_leave, must_leave = may_leave | ended, must_leave | ended
        s_lo, s_up = w_lo.sum(-1, keepdims=True), w_up.sum(-1, keepdims=True)
        p_lo = np.where(may_leave, 0.0, w_lo / np.maximum(s_up, 1e-300))
        p_up = np.where(s_lo > 0, np.minimum(w_up / np.maximum(s_lo, 1e-300), 1.0), (w_up > 0).astype(float))
        p_up = np.where(must_leave, 0.0, p_up)
        successors = np.concatenate(
            [np.where(known_centre, abstract, unknown), np.full_like(abstract[..., :1], unknown)], -1
        )
        p_lo = np.concatenate([p_lo, must_leave.astype(float)], -1)
        p_up = np.concatenate([p_up, may_leave.astype(float)], -1)
        if self.sink:
            ends = (self.memory["terminated"][of] & (gaps == 0))[..., None]  # observed: the sink
            successors = np.where(ends, sink, successors)
            first = np.arange(successors.shape[-1]) == 0
            p_lo = np.where(ends, first.astype(float), p_lo)
            p_up = np.where(ends, first.astype(float), p_up)
        return {"r_lo": r_lo, "r_up": r_up, "successors": successors, "p_lo": p_lo, "p_up": p_up}

    def build_abstraction(self) -> tuple[BoundedMDP, np.ndarray, np.ndarray]:
        """The bounded-parameter MDP over visited macrostates (+ unknown, + sink), docs/design.md §4 steps 2–3.

        Abstract state ``x`` is the ``x``-th visited cell; its actions are the (at most
        ``max_actions_per_state`` most recent) actions executed there, in memory order (``slot``). Each is
        evaluated (:meth:`_transfer`) at up to ``max_eval_states`` random visited states of the cell and
        the bounds are averaged over them.

        :return: ``(bmdp, cell_of_sample, slot_of_sample)`` for every memory sample (slot −1: not an action).
        """
        n_samples = len(self.memory["rewards"])
        if self.transfer == "estimated":
            self.displacement_model.fit(self.memory["obs"], self.memory["actions"], self.memory["next_obs"])
        visited, cell_of_sample = np.unique(self.grid.index(self.memory["obs"]), return_inverse=True)
        n_visited = self._n_visited = len(visited)
        unknown, sink = n_visited, n_visited + 1
        n_states = n_visited + 1 + int(self.sink)
        self._abstract_of_cell = np.full(self.grid.n_cells, unknown)
        self._abstract_of_cell[visited] = np.arange(n_visited)

        # A cell's actions are its max_actions_per_state most recent samples (slot -1: not an action);
        # up to max_eval_states random samples of the cell evaluate each of them.
        counts = np.bincount(cell_of_sample, minlength=n_visited)
        rank = np.arange(n_samples) - np.repeat(np.cumsum(counts) - counts, counts)  # in cell order
        rank_of_sample = np.empty(n_samples, dtype=int)
        rank_of_sample[np.argsort(cell_of_sample, kind="stable")] = rank
        kept = np.minimum(counts, self.max_actions_per_state)
        slot_of_sample = rank_of_sample - (counts - kept)[cell_of_sample]
        act = np.flatnonzero(slot_of_sample >= 0)
        n_actions = int(kept.max())
        shuffled = np.lexsort((self.rng.random(n_samples), cell_of_sample))
        n_eval = np.minimum(counts, self.max_eval_states)
        evaluators = np.zeros((n_visited, int(n_eval.max())), dtype=int)
        keep = rank < self.max_eval_states
        evaluators[cell_of_sample[shuffled][keep], rank[keep]] = shuffled[keep]
        cell, slot = cell_of_sample[act], slot_of_sample[act]
        at = evaluators[cell]  # (n_actions total, E): where each action is evaluated
        weight = (np.arange(at.shape[1]) < n_eval[cell][:, None]) / n_eval[cell][:, None]
        pairs = self._transfer(at, np.broadcast_to(act[:, None], at.shape))

        R_lo = np.zeros((n_states, n_actions))
        R_up = np.zeros((n_states, n_actions))
        R_lo[cell, slot] = (weight * pairs["r_lo"]).sum(1)
        R_up[cell, slot] = (weight * pairs["r_up"]).sum(1)
        row = (cell * n_actions + slot)[:, None, None]
        flat = (row * n_states + pairs["successors"]).ravel()
        size = n_states * n_actions * n_states
        P_lo = np.bincount(flat, (weight[..., None] * pairs["p_lo"]).ravel(), size).reshape(
            n_states, n_actions, n_states
        )
        P_up = np.bincount(flat, (weight[..., None] * pairs["p_up"]).ravel(), size).reshape(
            n_states, n_actions, n_states
        )
        # Pad each state to the common action count with copies of its first action.
        pad = np.arange(n_actions)[None, :] >= kept[:, None]
        for array in (P_lo, P_up, R_lo, R_up):
            array[:n_visited][pad] = np.broadcast_to(array[:n_visited, :1], array[:n_visited].shape)[pad]
        for absorbing in (unknown, sink) if self.sink else (unknown,):
            P_lo[absorbing, :, absorbing] = P_up[absorbing, :, absorbing] = 1.0
        # Unexplored = assumed bad: the unknown macrostate first gets the worst reward forever.
        R_lo[unknown] = R_up[unknown] = self.memory["rewards"].min()
        P_up = np.minimum(P_up, 1.0)
        P_lo = np.minimum(P_lo, P_up)  # float sums can overshoot by an ulp
        return BoundedMDP(P_lo, P_up, R_lo, R_up, self.gamma), cell_of_sample, slot_of_sample

    def solve(self, bmdp: BoundedMDP) -> tuple[np.ndarray, np.ndarray]:
        """Step 4: pessimistic IVI (VI when the intervals are points); then the unknown macrostate takes the
        minimum value seen and IVI runs again from there. Returns ``(V_lo, V_up)``."""
        n_visited = self._n_visited
        tol = self._value_tolerance(bmdp.R_lo, bmdp.R_up)
        kwargs = {"order": "pessimistic", "max_iterations": self.value_iterations, "tol": tol}
        result = interval_value_iteration(bmdp, **kwargs)
        worst = float(result.lower[:n_visited].min())
        R_lo, R_up = bmdp.R_lo.copy(), bmdp.R_up.copy()
        R_lo[n_visited] = R_up[n_visited] = (1 - self.gamma) * worst  # its value becomes exactly `worst`
        bmdp = BoundedMDP(bmdp.P_lo, bmdp.P_up, R_lo, R_up, self.gamma)
        result = interval_value_iteration(bmdp, initial=(result.lower, result.upper), **kwargs)
        self._ivi_iterations = result.iterations
        return result.lower, result.upper

    # ------------------------------------------------------------------ projection
    def projection_targets(
        self,
        new: np.ndarray,
        cell_of_sample: np.ndarray,
        slot_of_sample: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> np.ndarray:
        """Step 5's targets: at each new state, every action of its macrostate is evaluated
        (:meth:`_transfer`, one step ahead on the abstract values); the target is the state's own action
        if it is optimal under the pessimistic order, else the nearest optimal one.

        Choosing per state rather than once per macrostate keeps the targets of a cell as different as
        its states: one best action per cell would pull the policy toward a piecewise-constant one.
        """
        actions = self.memory["actions"]
        act = np.flatnonzero(slot_of_sample >= 0)
        n_actions = int(slot_of_sample.max()) + 1
        members = np.full((self._n_visited, n_actions), -1)
        members[cell_of_sample[act], slot_of_sample[act]] = act
        targets = actions[new].copy()
        chunk = max(1, 50_000 // n_actions)  # bounds the memory of the pair arrays
        for start in range(0, len(new), chunk):
            rows_new = new[start : start + chunk]
            of = members[cell_of_sample[rows_new]]  # (n, M) candidate samples, -1 = padding
            valid = of >= 0
            of = np.where(valid, of, rows_new[:, None])
            pairs = self._transfer(np.broadcast_to(rows_new[:, None], of.shape), of)
            bounds = pairs["successors"], pairs["p_lo"], pairs["p_up"]
            q_lo = pairs["r_lo"] + self.gamma * extremal_expectation(*bounds, lower, minimise=True)
            q_up = pairs["r_up"] + self.gamma * extremal_expectation(*bounds, upper, minimise=False)
            targets[start : start + chunk] = self._choose_targets(rows_new, of, valid, q_lo, q_up)
        return targets

    def _value_tolerance(self, r_lo: np.ndarray, r_up: np.ndarray) -> float:
        """Value iteration stops when values move by at most 10⁻⁶ of the largest discounted return."""
        return 1e-6 * max(float(np.abs(r_lo).max() + np.abs(r_up).max()) / (1 - self.gamma), 1e-12)

    def _choose_targets(
        self, rows: np.ndarray, of: np.ndarray, valid: np.ndarray, q_lo: np.ndarray, q_up: np.ndarray
    ) -> np.ndarray:
        """At memory rows ``rows``, among candidate samples ``of`` ``(n, M)`` with action-value bounds
        ``[q_lo, q_up]``: the row's own action if it is optimal under the pessimistic order, else the
        nearest optimal one."""
        actions = self.memory["actions"]
        q_lo, q_up = np.where(valid, q_lo, -np.inf), np.where(valid, q_up, -np.inf)
        index = np.arange(len(rows))
        best = interval_argmax(th.as_tensor(q_lo), th.as_tensor(q_up), order="pessimistic").numpy()
        tol = 1e-9 * (1.0 + np.abs(q_lo[index, best]))[:, None]
        optimal = valid & (q_lo >= q_lo[index, best][:, None] - tol) & (q_up >= q_up[index, best][:, None] - tol)
        own = (optimal & (of == rows[:, None])).any(axis=1)
        candidates = actions[of]  # (n, M, A)
        distance = np.where(optimal, np.linalg.norm(candidates - actions[rows][:, None], axis=-1), np.inf)
        nearest = candidates[index, distance.argmin(axis=1)]
        return np.where(own[:, None], actions[rows], nearest)

    def fitted_targets(self, new: np.ndarray) -> np.ndarray:
        """Steps 2–5 with ``values="fitted"`` (:mod:`lipsafe.dpo.fitted`): every memory state evaluates the
        actions of its ``n_candidates`` nearest memory states, a quadratic value is fitted by pessimistic
        value iteration on them, and the targets at the new states are chosen as :meth:`projection_targets`
        chooses them."""
        from scipy.spatial import cKDTree  # where used: importing lipsafe stays light

        obs = self.memory["obs"]
        if self.transfer == "estimated":
            self.displacement_model.fit(obs, self.memory["actions"], self.memory["next_obs"])
        rows = np.arange(len(obs))
        k = min(self.n_candidates, len(obs))
        of = cKDTree(obs).query(obs, k)[1].reshape(len(obs), k)
        # Its own action is always a candidate (samples at one state can push it out of the k nearest).
        of[:, -1] = np.where((of == rows[:, None]).any(axis=1), of[:, -1], rows)
        boxes = self._successor_boxes(np.broadcast_to(rows[:, None], of.shape), of)
        terminated, observed = self.memory["terminated"][of], boxes["gaps"] == 0
        to_sink = terminated & observed & self.sink
        beyond = leaves_box(boxes["shifted"], boxes["radius"], *data_box(obs))
        to_unknown = (terminated & ~observed) | boxes["untrusted"] | beyond
        tol = self._value_tolerance(boxes["r_lo"], boxes["r_up"])
        solution = fitted_value_iteration(
            self.value_model, obs, boxes, to_sink, to_unknown, self.gamma, self.value_iterations, tol
        )
        self._ivi_iterations, self.value_residual = solution.iterations, solution.residual
        return self._choose_targets(new, of[new], np.ones(of[new].shape, bool), solution.q_lo[new], solution.q_up[new])

    def _project(self, observations: np.ndarray, targets: np.ndarray) -> float:
        """Regress the policy onto the targets: squared error plus ``λ ‖θ − θ_old‖₁`` (Adam)."""
        old = [p.detach().clone() for p in self.policy.parameters()]
        optimizer = th.optim.Adam(self.policy.parameters(), lr=self.lr_schedule(self._current_progress_remaining))
        obs_t = th.as_tensor(observations, dtype=th.float32, device=self.device)
        target_t = th.as_tensor(targets, dtype=th.float32, device=self.device)
        loss_value = 0.0
        for _ in range(self.projection_steps):
            squared = ((self.policy.mean_actions(obs_t) - target_t) ** 2).sum(dim=1).mean()
            proximal = sum((p - p0).abs().sum() for p, p0 in zip(self.policy.parameters(), old, strict=True))
            loss = squared + self.proximal_coef * proximal
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            loss_value = float(squared.detach())
        return loss_value

    def _learn_iteration(self, callback: BaseCallback) -> bool:
        # 1. Deterministic sampling: the policy itself, never a random action.
        episodes = self.run_episodes(callback, self.n_episodes, self._act, random=False)
        if episodes is None:
            return False
        new = self._remember(episodes)
        if self.values == "fitted":  # 2–5 on the visited states themselves
            targets = self.fitted_targets(new)
            n_abstract = len(self.memory["obs"])
            n_actions = n_abstract * min(self.n_candidates, n_abstract)
            width = 2 * self.value_residual / (1 - self.gamma)  # of the interval V̂ ± ε̂ / (1 − γ)
        else:
            # 2–3. Macrostates and the Lipschitz transfer of executed actions: a bounded-parameter MDP.
            bmdp, cell_of_sample, slot_of_sample = self.build_abstraction()
            # 4. Its pessimistic interval values.
            lower, upper = self.solve(bmdp)
            # 5. Targets at the new states, and the proximal regression onto them.
            targets = self.projection_targets(new, cell_of_sample, slot_of_sample, lower, upper)
            n_abstract, n_actions = self._n_visited, int((slot_of_sample >= 0).sum())
            width = float((upper - lower)[: self._n_visited].mean())
        changed = self.changed_targets = float(np.mean(np.any(targets != self.memory["actions"][new], axis=1)))
        loss = self._project(self.memory["obs"][new], targets)
        self._n_updates += 1
        self.logger.record("train/abstract_states", n_abstract)
        self.logger.record("train/abstract_actions", n_actions)
        self.logger.record("train/interval_width", width)
        self.logger.record("train/projection_loss", loss)
        self.logger.record("train/changed_targets", changed)
        self.logger.record("train/value_iterations", self._ivi_iterations)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        return True
