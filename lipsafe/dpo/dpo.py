"""DPO: deterministic policy optimisation through a bounded-parameter abstraction (DESIGN.md §4; thesis §1.4)."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from lipsafe.episodic import EpisodicAlgorithm, observations_tensor
from lipsafe.lipschitz import interval_argmax
from lipsafe.policies import DeterministicPolicy, LinearPolicy, RBFPolicy
from lipsafe.tabular import BoundedMDP, interval_q_values, interval_value_iteration

SelfDPO = TypeVar("SelfDPO", bound="DPO")


class GridAbstraction:
    """Macrostates: the cells of a regular grid over the clip box ``[low, high]`` (states outside are clipped).

    :param low: lower corner, one value per observation dimension.
    :param high: upper corner.
    :param bins: cells per dimension (an int or one per dimension).
    """

    def __init__(self, low: Sequence[float], high: Sequence[float], bins: int | Sequence[int]):
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        self.bins = np.broadcast_to(np.asarray(bins, dtype=int), self.low.shape).copy()
        if not (np.isfinite(self.low).all() and np.isfinite(self.high).all() and (self.high > self.low).all()):
            raise ValueError(f"the clip box needs finite low < high, got low={self.low}, high={self.high}")
        if (self.bins < 1).any():
            raise ValueError(f"bins must be >= 1 per dimension, got {bins}")
        self.width = (self.high - self.low) / self.bins
        self.n_cells = int(np.prod(self.bins))

    def coordinates(self, states: np.ndarray) -> np.ndarray:
        """Integer cell coordinates ``(..., d)`` of states (clipped into the grid)."""
        return np.clip(np.floor((states - self.low) / self.width).astype(int), 0, self.bins - 1)

    def index(self, states: np.ndarray) -> np.ndarray:
        """Flat cell index of each state."""
        return np.ravel_multi_index(np.moveaxis(self.coordinates(states), -1, 0), self.bins)

    def cells_hit(self, lower: np.ndarray, upper: np.ndarray) -> list[int]:
        """Flat indices of every cell that the box ``[lower, upper]`` intersects."""
        first, last = self.coordinates(lower), self.coordinates(upper)
        ranges = [range(a, b + 1) for a, b in zip(first, last, strict=True)]
        return [int(np.ravel_multi_index(cell, self.bins)) for cell in itertools.product(*ranges)]


class DPO(EpisodicAlgorithm):
    """DPO: learn a linear or RBF policy while executing it deterministically (DESIGN.md §4; thesis draft §1.4).

    Each iteration (1) runs the policy for ``n_episodes`` without noise; (2) groups the samples kept
    in memory by grid macrostate; (3) evaluates each executed action ``a_k`` of a macrostate ``X`` at
    the other visited states ``s_j`` of ``X`` by shifting its displacement, ``ŝ' = s_j + (s'_k − s_k)``,
    within the box ``± L_Δs ‖s_j − s_k‖``: the macrostates a box surely lands in give ``p_lo(X' | X, a_k)``,
    those it may land in ``p_up``; (4) solves this bounded-parameter MDP — whose actions are exactly
    the actions executed in each macrostate — by pessimistic Interval Value Iteration (value iteration
    when ``L_Δs = L_R = 0``), unvisited macrostates taking the minimum value seen; (5) regresses the
    policy onto the target actions (the current action where it is optimal for its macrostate, else
    the nearest optimal one) with an L1 proximal term ``λ ‖θ − θ_old‖₁``.

    :param policy: ``"LinearPolicy"``, ``"RBFPolicy"`` or a :class:`~lipsafe.policies.DeterministicPolicy`.
    :param env: the environment (1-D Box observations and actions, one env) or its id.
    :param n_episodes: deterministic episodes per iteration.
    :param gamma: discount factor of the abstract MDP.
    :param bins: grid cells per observation dimension.
    :param clip_low: lower corner of the grid (default: the observation bounds, which must be finite).
    :param clip_high: upper corner of the grid.
    :param sink: send terminal transitions to an absorbing sink macrostate of value 0.
    :param lipschitz_delta: ``L_Δs`` of the displacement transfer (0: point estimates).
    :param lipschitz_reward: ``L_R``: a transferred reward lies in ``r_k ± L_R ‖s_j − s_k‖``.
    :param buffer_size: samples kept in memory (FIFO) to build the abstraction.
    :param max_eval_states: at most this many states ``s_j`` per macrostate evaluate each action.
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
        lipschitz_reward: float = 0.0,
        reward_function: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
        buffer_size: int = 2_000,
        max_eval_states: int = 20,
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
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        for name, value in (
            ("n_episodes", n_episodes),
            ("buffer_size", buffer_size),
            ("max_eval_states", max_eval_states),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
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
        self.lipschitz_delta, self.lipschitz_reward = float(lipschitz_delta), float(lipschitz_reward)
        self.reward_function = reward_function
        self.buffer_size, self.max_eval_states = buffer_size, max_eval_states
        self.projection_steps, self.proximal_coef = projection_steps, float(proximal_coef)
        self.value_iterations = value_iterations
        self.random_actions = 0  # DPO never draws an action at random
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)
        low = self.observation_space.low if self.clip_low is None else self.clip_low
        high = self.observation_space.high if self.clip_high is None else self.clip_high
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                "the observation space is unbounded: give DPO a clip box, clip_low= and clip_high= (the region "
                "the grid of macrostates covers; states outside are clipped into its border cells)"
            )
        self.grid = GridAbstraction(low, high, self.bins)
        self.memory: dict[str, np.ndarray] = {}
        self.rng = np.random.default_rng(self.seed)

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
    def build_abstraction(self) -> tuple[BoundedMDP, list[np.ndarray], np.ndarray]:
        """The bounded-parameter MDP over visited macrostates (+ unknown, + sink), DESIGN.md §4 steps 2–3.

        :return: ``(bmdp, actions_of, cell_of_sample)``: ``actions_of[x]`` lists the memory indices of the
            samples whose actions are abstract state ``x``'s actions (in order); ``cell_of_sample`` maps each
            memory sample to its abstract state.
        """
        obs, rewards, actions = self.memory["obs"], self.memory["rewards"], self.memory["actions"]
        next_obs, terminated = self.memory["next_obs"], self.memory["terminated"]
        cells = self.grid.index(obs)
        visited, cell_of_sample = np.unique(cells, return_inverse=True)
        n_visited = len(visited)
        unknown, sink = n_visited, n_visited + 1
        n_states = n_visited + 1 + int(self.sink)
        abstract_of_cell = {int(c): i for i, c in enumerate(visited)}
        actions_of = [np.flatnonzero(cell_of_sample == x) for x in range(n_visited)]
        n_actions = max(len(a) for a in actions_of)
        P_lo = np.zeros((n_states, n_actions, n_states))
        P_up = np.zeros((n_states, n_actions, n_states))
        R_lo = np.zeros((n_states, n_actions))
        R_up = np.zeros((n_states, n_actions))
        for x, members in enumerate(actions_of):
            evaluators = members
            if len(evaluators) > self.max_eval_states:
                evaluators = self.rng.choice(members, self.max_eval_states, replace=False)
            weight = 1.0 / len(evaluators)
            for slot, k in enumerate(members):
                gaps = np.linalg.norm(obs[evaluators] - obs[k], axis=1)
                shifted = obs[evaluators] + (next_obs[k] - obs[k])  # ŝ'_j = s_j + (s'_k − s_k)
                if self.reward_function is not None:
                    # The reward of a_k at each evaluator state, from the known reward function.
                    repeated = np.repeat(actions[k][None], len(evaluators), axis=0)
                    known = np.asarray(self.reward_function(obs[evaluators], repeated, shifted), dtype=np.float64)
                    R_lo[x, slot] = R_up[x, slot] = float(known.mean())
                else:
                    transferred = rewards[k] + np.outer(gaps, [-self.lipschitz_reward, self.lipschitz_reward])
                    R_lo[x, slot], R_up[x, slot] = transferred.mean(axis=0)
                if terminated[k] and self.sink:
                    P_lo[x, slot, sink] = P_up[x, slot, sink] = 1.0
                    continue
                radius = self.lipschitz_delta * gaps
                for centre, r in zip(shifted, radius, strict=True):
                    hits = {abstract_of_cell.get(c, unknown) for c in self.grid.cells_hit(centre - r, centre + r)}
                    for y in hits:
                        P_up[x, slot, y] += weight
                    if len(hits) == 1:
                        P_lo[x, slot, hits.pop()] += weight
            # Pad to the common action count by repeating the first action (ties keep the first).
            for slot in range(len(members), n_actions):
                P_lo[x, slot], P_up[x, slot] = P_lo[x, 0], P_up[x, 0]
                R_lo[x, slot], R_up[x, slot] = R_lo[x, 0], R_up[x, 0]
        for absorbing in (unknown, sink) if self.sink else (unknown,):
            P_lo[absorbing, :, absorbing] = P_up[absorbing, :, absorbing] = 1.0
        # Unexplored = assumed bad: the unknown macrostate first gets the worst reward forever.
        R_lo[unknown] = R_up[unknown] = rewards.min()
        P_up = np.minimum(P_up, 1.0)
        return BoundedMDP(P_lo, P_up, R_lo, R_up, self.gamma), actions_of, cell_of_sample

    def solve(self, bmdp: BoundedMDP, n_visited: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pessimistic IVI (VI when the intervals are points), then the unknown state takes the min value seen."""
        result = interval_value_iteration(bmdp, order="pessimistic", max_iterations=self.value_iterations)
        unknown = n_visited
        worst = float(result.lower[:n_visited].min())
        R_lo, R_up = bmdp.R_lo.copy(), bmdp.R_up.copy()
        R_lo[unknown] = R_up[unknown] = (1 - self.gamma) * worst  # its value becomes exactly `worst`
        bmdp = BoundedMDP(bmdp.P_lo, bmdp.P_up, R_lo, R_up, self.gamma)
        result = interval_value_iteration(bmdp, order="pessimistic", max_iterations=self.value_iterations)
        q_lo, q_up = interval_q_values(bmdp, result.lower, result.upper)
        return result.lower, result.upper, q_lo, q_up

    # ------------------------------------------------------------------ projection
    def projection_targets(
        self,
        new: np.ndarray,
        actions_of: list[np.ndarray],
        cell_of_sample: np.ndarray,
        q_lo: np.ndarray,
        q_up: np.ndarray,
    ) -> np.ndarray:
        """Per new sample: its own action if optimal (pessimistic order) in its macrostate, else the nearest optimal."""
        actions = self.memory["actions"]
        targets = actions[new].copy()
        for row, k in enumerate(new):
            x = cell_of_sample[k]
            members = actions_of[x]
            lower, upper = q_lo[x, : len(members)], q_up[x, : len(members)]
            best = int(interval_argmax(th.as_tensor(lower), th.as_tensor(upper), order="pessimistic"))
            optimal = members[(lower >= lower[best] - 1e-9) & (upper >= upper[best] - 1e-9)]
            if k in optimal:
                continue
            distances = np.linalg.norm(actions[optimal] - actions[k], axis=1)
            targets[row] = actions[optimal[np.argmin(distances)]]
        return targets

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
        episodes = self.run_episodes(callback, self.n_episodes, self._act, random=False)
        if episodes is None:
            return False
        new = self._remember(episodes)
        bmdp, actions_of, cell_of_sample = self.build_abstraction()
        n_visited = len(actions_of)
        lower, upper, q_lo, q_up = self.solve(bmdp, n_visited)
        targets = self.projection_targets(new, actions_of, cell_of_sample, q_lo, q_up)
        changed = float(np.mean(np.any(targets != self.memory["actions"][new], axis=1)))
        loss = self._project(self.memory["obs"][new], targets)
        self._n_updates += 1
        self.logger.record("train/abstract_states", n_visited)
        self.logger.record("train/abstract_actions", int(sum(len(a) for a in actions_of)))
        self.logger.record("train/interval_width", float((upper - lower)[:n_visited].mean()))
        self.logger.record("train/projection_loss", loss)
        self.logger.record("train/changed_targets", changed)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        return True

    def learn(
        self: SelfDPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "DPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDPO:
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
