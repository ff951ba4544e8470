"""Hindsight relabelling with neighbours: stable-baselines3's ``HerReplayBuffer`` whose samples carry
each transition's nearest stored transitions, relabelled for the sample's goal (docs/guide.md, "Goals").

What the neighbour query runs on. In a goal-conditioned task the goal does not move the system: a
stored transition ``(s_j, a_j, s'_j)`` is as valid for any desired goal ``g`` as for the one it was
collected with, and only its reward ``compute_reward(achieved_goal'_j, g)`` changes. So distances are
taken on every observation entry **except** ``desired_goal`` (the observation and the achieved goal),
and each neighbour is returned *relabelled with its query's goal*: its ``desired_goal`` (before and
after the step) is the query's, its reward is recomputed by the environment's ``compute_reward`` for
that goal (never copied), its cost and termination are its own. A neighbour then differs from its
query only in the entries the distance measured, so ``d_S`` is the distance in the space the networks
see and the Lipschitz intervals hold as they do without goals. Neighbours come from every stored
transition (also from the running episode and from episodes the ring has begun to overwrite, which
HER itself no longer samples): relabelling a neighbour needs only its own transition.

Sampling is SB3's own (``HerReplayBuffer.sample``, the same random draws): with
``n_neighbour_queries`` ``0`` or ``None`` the batch is element for element the one ``HerReplayBuffer``
returns for the same seed. With ``0 < n_neighbour_queries < batch_size`` the batch is reordered (no
random draw) so that its first rows, the ones queried, mix real and relabelled transitions in the
batch's proportion (SB3 puts all real ones first).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from lipsafe.common.buffers import DictObservations, NeighbourReplayBufferSamples, Neighbours, NeighbourSearch

GOAL_KEYS = ("achieved_goal", "desired_goal")


class NeighbourHerReplayBuffer(DictObservations, NeighbourSearch, HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` whose samples also carry each transition's nearest stored transitions,
    relabelled with the sample's goal (see the module docs for what that means).

    :param buffer_size: max number of transitions (over all environments).
    :param observation_space: a Dict space with ``observation``, ``achieved_goal`` and ``desired_goal``
        (gymnasium-robotics' goal environments).
    :param action_space: the action space.
    :param env: the training VecEnv (its first environment's ``compute_reward`` relabels rewards; SB3's
        off-policy algorithms pass it).
    :param device: where sampled tensors go.
    :param n_envs: number of parallel environments.
    :param optimize_memory_usage: not supported (as in SB3's ``HerReplayBuffer``).
    :param handle_timeout_termination: treat time-limit truncation as non-terminal (SB3 semantics).
    :param n_sampled_goal: relabelled transitions per real one (SB3's meaning).
    :param goal_selection_strategy: ``"future"``, ``"final"`` or ``"episode"`` (SB3's meaning).
    :param copy_info_dict: store ``infos`` and pass them to ``compute_reward`` (for samples and neighbours).
    :param n_neighbours: ``K``, neighbours returned with every queried transition.
    :param metric_scale: optional per-dimension factor on the distance entries (``achieved_goal`` and
        ``observation`` flattened in sorted key order), in addition to ``VecNormalize``'s scaling.
    :param big_rebuild: inserts between full index rebuilds (see :mod:`lipsafe.common.neighbours`).
    :param small_rebuild: inserts between rebuilds of the index's small tree.
    :param neighbour_cache: cache each sampled transition's neighbours (see :class:`~lipsafe.NeighbourReplayBuffer`).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv | None,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        n_neighbours: int = 16,
        metric_scale: np.ndarray | list[float] | None = None,
        big_rebuild: int = 16_384,
        small_rebuild: int = 256,
        neighbour_cache: bool = False,
    ):
        if not isinstance(observation_space, spaces.Dict) or not set(GOAL_KEYS) <= set(observation_space.spaces):
            raise TypeError(
                "NeighbourHerReplayBuffer needs a goal environment's Dict observation space with "
                f"'achieved_goal' and 'desired_goal' entries, got {observation_space}"
            )
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage is not supported with hindsight relabelling (as in SB3)")
        if isinstance(goal_selection_strategy, str) and goal_selection_strategy.lower() not in (
            "future",
            "final",
            "episode",
        ):
            raise ValueError(
                f"goal_selection_strategy must be 'future', 'final' or 'episode', got {goal_selection_strategy!r}"
            )
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            env,
            device,
            n_envs,
            False,
            handle_timeout_termination,
            n_sampled_goal,
            goal_selection_strategy,
            copy_info_dict,
        )
        self._init_neighbours(n_neighbours, metric_scale, big_rebuild, small_rebuild, neighbour_cache)
        self._drawn: dict[str, np.ndarray] = {}

    def _distance_keys(self) -> list[str]:
        return sorted(key for key in self.obs_shape if key != "desired_goal")

    # ---------------------------------------------------------------- pickling (both parents' rules)
    def __getstate__(self) -> dict[str, Any]:
        state = NeighbourSearch.__getstate__(self)
        state.pop("env", None)  # as HerReplayBuffer: environments are not pickled, set_env() restores it
        state["_drawn"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.env = None

    # ---------------------------------------------------------------- storage
    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        row = self.pos
        self._store_costs(infos)
        super().add(obs, next_obs, action, reward, done, infos)
        self._after_add(row)

    # ---------------------------------------------------------------- sampling
    # SB3's sample() draws the rows and the new goals; these hooks record them for the neighbour query.
    def _get_real_samples(self, batch_indices, env_indices, env=None):
        self._drawn["real"] = (batch_indices, env_indices)
        return super()._get_real_samples(batch_indices, env_indices, env)

    def _get_virtual_samples(self, batch_indices, env_indices, env=None):
        self._drawn["virtual"] = (batch_indices, env_indices)
        return super()._get_virtual_samples(batch_indices, env_indices, env)

    def _sample_goals(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        goals = super()._sample_goals(batch_indices, env_indices)
        self._drawn["goals"] = goals
        return goals

    def sample(  # type: ignore[override]
        self, batch_size: int, env: VecNormalize | None = None, n_neighbour_queries: int | None = None
    ) -> NeighbourReplayBufferSamples:
        """SB3's HER sample, each queried transition with its ``n_neighbours`` nearest stored transitions
        relabelled for its goal.

        :param batch_size: number of transitions (SB3's draws: ``1 / (n_sampled_goal + 1)`` of them real).
        :param env: the ``VecNormalize`` the networks see through, if any.
        :param n_neighbour_queries: as :meth:`lipsafe.NeighbourReplayBuffer.sample` (see the module docs
            for the order of the batch when it is a strict subset).
        """
        n_queries = batch_size if n_neighbour_queries is None else int(n_neighbour_queries)
        if not 0 <= n_queries <= batch_size:
            raise ValueError(f"n_neighbour_queries must be in [0, batch_size={batch_size}], got {n_neighbour_queries}")
        self._drawn = {}
        her = HerReplayBuffer.sample(self, batch_size, env)  # NeighbourSearch.sample is next in the MRO
        real_rows, real_envs = self._drawn["real"]
        virtual_rows, virtual_envs = self._drawn["virtual"]
        rows = np.concatenate([real_rows, virtual_rows])
        envs = np.concatenate([real_envs, virtual_envs])
        goals = np.concatenate([self.observations["desired_goal"][real_rows, real_envs], self._drawn["goals"]])
        self._drawn = {}
        fields = list(her)[:5]  # discounts: None in HER (no n-step returns)
        if 0 < n_queries < batch_size:
            order = _interleaved(len(real_rows), len(virtual_rows))
            rows, envs, goals = rows[order], envs[order], goals[order]
            fields = [_take(field, order) for field in fields]
        slots = rows * self.n_envs + envs
        costs = self.to_torch(self.costs[rows, envs].reshape(-1, 1))
        if n_queries == 0:
            return self._samples(fields, slots, costs, None)
        distances, neighbour_slots = self._query_sampled(slots[:n_queries], env)
        near = self._gather(neighbour_slots, distances, env, goals=goals[:n_queries])
        return self._samples(fields, slots, costs, near)

    def neighbours(
        self, observations: dict[str, np.ndarray], k: int | None = None, env: VecNormalize | None = None
    ) -> Neighbours:
        """The ``k`` stored transitions nearest to the query states (goal excluded from the distance),
        relabelled with each query's ``desired_goal``; ``observations`` in the stored units."""
        distances, slots = self._query_states(observations, k, env)
        return self._gather(slots, distances, env, goals=np.asarray(observations["desired_goal"]))

    def _neighbour_transitions(
        self, rows: np.ndarray, envs: np.ndarray, env: VecNormalize | None, goals: np.ndarray | None
    ) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor], np.ndarray]:
        """The stored transitions with ``desired_goal`` set to their query's goal (``goals[b]`` for row ``b``)
        and the rewards recomputed for it by ``compute_reward`` (never the stored ones)."""
        if goals is None:
            return super()._neighbour_transitions(rows, envs, env, goals)
        if self.env is None:
            raise RuntimeError(
                "NeighbourHerReplayBuffer needs its env to relabel rewards: call set_env(env) after loading"
            )
        shape = rows.shape
        flat_rows, flat_envs = rows.reshape(-1), envs.reshape(-1)
        goal = np.repeat(np.asarray(goals, dtype=self.observations["desired_goal"].dtype), shape[1], axis=0)

        def relabel(stored: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
            raw = {key: o[flat_rows, flat_envs] for key, o in stored.items()}
            raw["desired_goal"] = goal
            normalised = self._normalize_obs(raw, env)
            return {key: self.to_torch(v.reshape(*shape, *self.obs_shape[key])) for key, v in normalised.items()}

        infos = copy.deepcopy(self.infos[flat_rows, flat_envs]) if self.copy_info_dict else [{} for _ in flat_rows]
        achieved = self.next_observations["achieved_goal"][flat_rows, flat_envs]
        rewards = self.env.env_method("compute_reward", achieved, goal, infos, indices=[0])[0]
        rewards = self._normalize_reward(np.asarray(rewards, dtype=np.float32).reshape(shape), env)
        return relabel(self.observations), relabel(self.next_observations), rewards


def _interleaved(n_real: int, n_virtual: int) -> np.ndarray:
    """A deterministic order of ``n_real`` then ``n_virtual`` rows in which every prefix holds both in
    proportion (each group keeps its own order, so the draws stay uniform)."""
    position = np.concatenate(
        [(np.arange(n_real) + 0.5) / max(n_real, 1), (np.arange(n_virtual) + 0.5) / max(n_virtual, 1)]
    )
    return np.argsort(position, kind="stable")


def _take(field: Any, order: np.ndarray) -> Any:
    if isinstance(field, dict):
        return {key: _take(value, order) for key, value in field.items()}
    return field[th.as_tensor(order, device=field.device)]
