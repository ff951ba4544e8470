"""The cost-aware part of LSDPG (``cost_limit=``): cost critics, the shield on executed actions, the
Lagrange multiplier, and their logs (docs/design.md §5b).

A mixin of :class:`~lipsafe.LSDPG`, kept apart so that the reward-only algorithm reads as before;
every method here runs only when ``cost_limit`` is set. Shared with TD3-Lag: the cost storage of the
neighbour buffers, :class:`~lipsafe.cost.Lagrange`, :class:`~lipsafe.cost.EpisodeCosts` and
:func:`~lipsafe.cost.cost_critic_loss`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from lipsafe.buffers import NeighbourReplayBufferSamples
from lipsafe.cost import EpisodeCosts, Lagrange, cost_critic_loss, costs_of
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.shield import certified_cost_bound, shield
from lipsafe.nn import frozen, polyak_update


class CostAware:
    """Cost critics, shield and multiplier for :class:`~lipsafe.LSDPG` (see its ``cost_limit`` parameters)."""

    cost_limit: float | None

    @property
    def cost_aware(self) -> bool:
        return self.cost_limit is not None

    # ------------------------------------------------------------------ setup
    def _setup_cost(self) -> None:
        self.cost_critic = self.policy.cost_critic
        self.cost_critic_target = self.policy.cost_critic_target
        self.lagrange = Lagrange(self.cost_limit, self.lagrangian_multiplier_init, self.lambda_lr).to(self.device)
        if getattr(self, "episode_costs", None) is None or self.episode_costs.running.shape != (self.n_envs,):
            self.episode_costs = EpisodeCosts(self.n_envs, self.cost_window)
        # Which stored transitions the shield changed (pairs with the buffer; rebuilt with it).
        self._refused_rows = np.zeros((self.replay_buffer.buffer_size, self.n_envs), dtype=bool)
        self._last_refused = np.zeros(self.n_envs, dtype=bool)
        self._last_certified = np.zeros(self.n_envs, dtype=bool)
        if getattr(self, "shield_counts", None) is None:
            self.shield_counts = {"steps": 0, "refused": 0, "certified": 0, "false_certifications": 0}

    # ------------------------------------------------------------------ acting
    def _cost_values(self, observations: Any, actions: th.Tensor) -> th.Tensor:
        """Pessimistic cost-to-go ``max_k Q_c,k(s, a)``, ``(rows, 1)``."""
        return th.max(th.cat(self.cost_critic(observations, actions), dim=1), dim=1, keepdim=True).values

    @th.no_grad()
    def _shield_actions(self, buffer_action: np.ndarray, fallback: np.ndarray | None) -> np.ndarray:
        """The executed actions: ``buffer_action`` (the deterministic candidate) where certified, else the
        largest certified step toward it from ``fallback`` (the initial policy's action; ``None``: the
        executed neighbour action of lowest bound), else the fallback."""
        live = self.replay_buffer.size_live()
        if live == 0:
            return buffer_action
        near = self.replay_buffer.neighbours(
            self._stored_observation(), k=min(self.n_neighbours, live), env=self._vec_normalize_env
        )
        n, k = near.mask.shape
        neighbour_actions = near.actions.reshape(n, k, -1)
        if self.shield_bound == "critic":  # the ablation: a plain critic threshold, as Recovery RL does
            obs, _ = self.policy.obs_to_tensor(self._last_obs)

            def bound_of(candidates: th.Tensor) -> th.Tensor:
                m = candidates.shape[1]
                rows = intervals.map_obs(lambda o: o.repeat_interleave(m, dim=0), obs)
                return self._cost_values(rows, candidates.reshape(n * m, -1)).reshape(n, m)

        else:
            flat = intervals.merge_neighbours(near.observations)
            costs = self._cost_values(flat, neighbour_actions.reshape(n * k, -1)).reshape(n, k)
            lipschitz = self._cost_lipschitz()

            def bound_of(candidates: th.Tensor) -> th.Tensor:
                if lipschitz is None:  # no estimate yet: nothing can be certified
                    return th.full(candidates.shape[:2], float("inf"))
                return certified_cost_bound(
                    candidates, neighbour_actions, near.distances, costs, near.mask, lipschitz, self.shield_radius
                )

        candidate = th.as_tensor(buffer_action, dtype=th.float32)
        if fallback is None:  # the executed neighbour action with the lowest certified bound
            bounds = bound_of(neighbour_actions)
            fallback_t = neighbour_actions[th.arange(n), bounds.argmin(dim=1)]
        else:
            fallback_t = th.as_tensor(fallback, dtype=th.float32)
        budget = th.as_tensor(np.maximum(self.cost_limit - self.episode_costs.running, 0.0), dtype=th.float32)
        decision = shield(candidate, fallback_t, bound_of, budget, self.shield_tolerance)
        self._last_refused = decision.refused.numpy()
        self._last_certified = decision.certified.numpy()
        self.shield_counts["steps"] += n
        self.shield_counts["refused"] += int(self._last_refused.sum())
        self.shield_counts["certified"] += int(self._last_certified.sum())
        return decision.actions.numpy().astype(buffer_action.dtype)

    def _cost_lipschitz(self) -> float | None:
        """``L_Qc`` for the shield: given, or the online estimate (``None`` before there is one)."""
        given = self.lipschitz.given["cost_q"]
        return float(given) if given != "auto" else self.lipschitz.estimates["cost_q"]

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        if self.cost_aware:
            costs = costs_of(infos)
            self.shield_counts["false_certifications"] += int((self._last_certified & (costs > 0)).sum())
            self._refused_rows[replay_buffer.pos] = self._last_refused
            self._last_refused = np.zeros(self.n_envs, dtype=bool)
            self._last_certified = np.zeros(self.n_envs, dtype=bool)
            self.episode_costs.add(infos, dones)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    # ------------------------------------------------------------------ training
    def cost_critic_loss(
        self, data: NeighbourReplayBufferSamples, virtual: intervals.VirtualTransitions | None, rows: Any, logs: dict
    ) -> th.Tensor:
        """Twin cost critics on ``c + γ_c (1 − d) max_k Q'_c,k(s', μ'(s') + ε)`` for real rows, plus
        ``cost_virtual_weight`` × the interval loss on virtual rows, whose interval is the reward's with
        ``c_j`` for ``r_j``, ``L_C`` for ``L_R`` and ``L_Qc`` for ``L_Q``."""
        batch_size = data.rewards.shape[0]
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        current = self.cost_critic(rows.observations, rows.actions)
        with th.no_grad():
            noise = rows.actions.clone().data.normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(rows.next_observations) + noise).clamp(-1, 1)
            next_costs = self.cost_critic_target(rows.next_observations, next_actions)
        loss = cost_critic_loss(
            tuple(c[:batch_size] for c in current), data.costs, data.dones,
            tuple(c[:batch_size] for c in next_costs), cost_gamma,
        )  # fmt: skip
        logs["train/cost_critic_loss"].append(loss.item())
        if virtual is None or self.cost_virtual_weight == 0:
            return loss
        with th.no_grad():
            next_value = th.max(th.cat(next_costs, dim=1), dim=1, keepdim=True).values[batch_size:]
            lipschitz_value = self._constant("cost_q") * (1.0 + self._policy_lipschitz())
            lower, upper = intervals.virtual_interval(
                virtual._replace(rewards=virtual.costs), next_value, cost_gamma, self._constant("cost"),
                lipschitz_value, self._constant("delta"),
            )  # fmt: skip
        n_used = virtual.use.sum().clamp(min=1.0)
        virtual_loss = sum(
            (self._virtual_errors(c[batch_size:], lower, upper) * virtual.use).sum() / n_used for c in current
        )
        logs["train/virtual_cost_critic_loss"].append(virtual_loss.item())
        return loss + self.cost_virtual_weight * virtual_loss

    def _lagrangian_dpg(self, observations: Any, policy_actions: th.Tensor, q_values: th.Tensor) -> th.Tensor:
        """TD3-Lag's ``(−Q_r + λ Q_c) / (1 + λ)`` (first cost critic), batch mean."""
        multiplier = self.lagrange.value if self.lagrangian else 0.0
        with frozen(self.cost_critic):
            cost_values = self.cost_critic.q1_forward(observations, policy_actions)
        return ((-q_values + multiplier * cost_values) / (1.0 + multiplier)).mean()

    def _shield_pull(self, data: NeighbourReplayBufferSamples, policy_actions: th.Tensor, logs: dict) -> th.Tensor:
        """``mean over refused rows ‖μ(s) − a_executed‖²``: where the shield refused ``μ(s)``, the actor
        learns the certified action that was executed instead (0 where nothing was refused)."""
        slots = data.indices.long().numpy()
        refused = th.as_tensor(self._refused_rows.reshape(-1)[slots], dtype=policy_actions.dtype).unsqueeze(1)
        logs["safety/refused_in_batch"].append(float(refused.mean()))
        gap = ((policy_actions - data.actions) ** 2).sum(dim=1, keepdim=True)
        return (gap * refused).sum() / refused.sum().clamp(min=1.0)

    @th.no_grad()
    def _update_cost_estimates(
        self, data: NeighbourReplayBufferSamples, n_queries: int, d_sa: th.Tensor, use: th.Tensor
    ) -> None:
        """Online ``L_C`` and ``L_Qc`` from the neighbour pairs, as for the reward side."""
        q_i = self._cost_values(intervals.map_obs(lambda o: o[:n_queries], data.observations), data.actions[:n_queries])
        q_j = self._cost_values(
            intervals.merge_neighbours(data.neighbour_observations),
            data.neighbour_actions.reshape(-1, data.neighbour_actions.shape[-1]),
        ).reshape(n_queries, -1)
        paired = use & (d_sa > 0)
        self.lipschitz.update("cost_q", ((q_i - q_j).abs() / d_sa)[paired])
        self.lipschitz.update("cost", ((data.costs[:n_queries] - data.neighbour_costs).abs() / d_sa)[paired])

    def _update_cost_targets(self) -> None:
        polyak_update(self.cost_critic.parameters(), self.cost_critic_target.parameters(), self.tau)

    def _update_lagrange(self) -> None:
        mean_cost = self.episode_costs.mean()
        if self.lagrangian and mean_cost is not None:
            self.lagrange.update(mean_cost)

    def _record_cost_logs(self) -> None:
        counts = self.shield_counts
        steps = max(counts["steps"], 1)
        self.logger.record("train/lagrange_multiplier", self.lagrange.value if self.lagrangian else 0.0)
        self.logger.record("safety/shield_fraction", counts["refused"] / steps)
        self.logger.record("safety/certified_fraction", counts["certified"] / steps)
        self.logger.record("safety/false_certifications", counts["false_certifications"])
        estimate = self._cost_lipschitz()
        self.logger.record("lipschitz/cost_critic", float("nan") if estimate is None else estimate)
        mean_cost = self.episode_costs.mean()
        if mean_cost is not None:
            self.logger.record("rollout/ep_cost_mean", mean_cost)
