"""SafeLSDPG: LSDPG with a cost budget — cost critics, a shield on what is executed, and TD3-Lag's
multiplier (docs/design.md §5b).

A subclass of :class:`~lipsafe.LSDPG` that changes only what a cost budget changes: what is executed
(:meth:`SafeLSDPG._sample_action`: the shield), what is recorded of a step (its cost), one more critic
step (the cost critics), the actor's objective (Lagrangian, plus the shield's refusals), the estimates of
the cost constants, the targets, the logs and what is saved. The shield's formulas are
:mod:`lipsafe.safe_lsdpg.shield`; the multiplier and the losses are shared with TD3-Lag
(:mod:`lipsafe.common.lagrange`, :mod:`lipsafe.common.losses`).
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
import torch as th

from lipsafe.common.cost_buffers import costs_of
from lipsafe.common.lagrange import EpisodeCosts, Lagrange, check_multiplier_settings
from lipsafe.common.losses import cost_critic_loss, lagrangian_actor_loss, pessimistic_cost, smoothed_target_actions
from lipsafe.common.validation import check_number
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.batch import Batch, QueriedRows
from lipsafe.lsdpg.constants import ConstantsSnapshot
from lipsafe.lsdpg.lsdpg import LSDPG, Info, optimizer_step
from lipsafe.nn import frozen
from lipsafe.safe_lsdpg.shield import certified_cost_bound, remaining_budget, shield


class SafeLSDPG(LSDPG):
    """The cost-aware LSDPG: :class:`~lipsafe.LSDPG` under a per-episode cost budget.

    Each step reports a cost ``c = info["cost"] ≥ 0``, stored beside the reward. On top of LSDPG:

    - twin **cost critics** on ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')`` (TD3-Lag's pessimistic target),
      with optional interval rows on the virtual transitions (``cost_virtual_weight``);
    - a **shield** on every executed action after the warm-up: the actor's action if its certified
      cost-to-go ``U_c(s, a) = min_j [max_k Q_c,k(s_j, a_j) + L_Qc · d_SA]`` over executed neighbours fits
      the allowance, else the largest certified step toward it from the controller's action, else the
      controller's action (:func:`~lipsafe.safe_lsdpg.shield.shield`). Deterministic throughout;
    - the actor's objective is TD3-Lag's ``(−Q_r + λ Q_c) / (1 + λ)`` plus ``shield_coef`` × the pull toward
      the executed action on rows where the shield refused the actor's;
    - ``λ`` is OmniSafe's multiplier (:class:`~lipsafe.common.lagrange.Lagrange`), stepped on the mean
      cost of the last ``cost_window`` training episodes against ``cost_limit``.

    The deployed policy (``predict``, ``evaluate_policy``) is the actor alone; the shield acts in training.

    :param policy: as :class:`~lipsafe.LSDPG`.
    :param env: as :class:`~lipsafe.LSDPG`; its steps report ``info["cost"]``.
    :param cost_limit: the budget of ``info["cost"]`` summed over one training episode, undiscounted
        (OmniSafe's meaning). The multiplier compares the mean episode cost with it; the shield allows
        an action whose certified cost-to-go fits what is left of it in the running episode
        (:func:`~lipsafe.safe_lsdpg.shield.remaining_budget`).
    :param shield: check every executed action after the warm-up (``False``: the ablation without it).
    :param shield_radius: executed neighbours farther than this (``d_SA``, normalised units) certify
        nothing; a state without one within it has bound ``+∞`` (only the fallback is executed).
    :param shield_tolerance: how much more certified cost-to-go than the fallback's own bound a step may
        have where the episode's budget is spent.
    :param shield_coef: weight of the actor's pull toward the executed action on rows where the shield
        refused ``μ(s)`` (``0``: off).
    :param shield_bound: ``"lipschitz"``: the certified bound ``min_j [Q_c(s_j, a_j) + L_Qc d_SA]``;
        ``"critic"``: the cost critic's own value at ``(s, a)`` (the ablation's plain threshold).
    :param lagrangian: a Lagrange multiplier on the cost critic in the actor loss (``False``: ``λ = 0``).
    :param lagrangian_multiplier_init: ``λ`` at the start (at least 1e-5, as OmniSafe).
    :param lambda_lr: learning rate of ``λ``'s optimizer.
    :param lambda_optimizer: name of a ``torch.optim`` optimizer for ``λ``.
    :param lagrangian_upper_bound: largest ``λ`` (``None``: unbounded).
    :param lambda_update_freq: environment steps between ``λ`` updates (``None``: every ``train()`` call).
    :param cost_window: finished training episodes whose mean cost ``λ`` compares with ``cost_limit``.
    :param cost_gamma: discount of the cost critics (``None``: ``gamma``).
    :param cost_virtual_weight: weight of the cost critics' interval loss on virtual rows (``0``: off;
        inert on the safe-improvement ablation, docs/results.md).
    :param lipschitz_cost: ``L_C`` (cost per unit of ``d_SA``), or ``"auto"``: online estimate.
    :param lipschitz_cost_q: ``L_Qc`` of the cost critic, or ``"auto"``: online estimate (the shield
        certifies nothing until there is one).
    :param kwargs: every other keyword is :class:`~lipsafe.LSDPG`'s.
    """

    cost_aware: ClassVar[bool] = True

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        shield: bool = True,
        shield_radius: float = 0.5,
        shield_tolerance: float = 0.0,
        shield_coef: float = 1.0,
        shield_bound: Literal["lipschitz", "critic"] = "lipschitz",
        lagrangian: bool = True,
        lagrangian_multiplier_init: float = 0.001,
        lambda_lr: float = 0.0035,
        lambda_optimizer: str = "Adam",
        lagrangian_upper_bound: float | None = None,
        lambda_update_freq: int | None = None,
        cost_window: int = 10,
        cost_gamma: float | None = None,
        cost_virtual_weight: float = 0.0,
        lipschitz_cost: float | Literal["auto"] = "auto",
        lipschitz_cost_q: float | Literal["auto"] = "auto",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        check_multiplier_settings(
            cost_limit, lagrangian_multiplier_init, lambda_lr, lambda_optimizer, lagrangian_upper_bound,
            lambda_update_freq, cost_window,
        )  # fmt: skip
        check_number("shield_radius", shield_radius, strict=True)
        check_number("shield_tolerance", shield_tolerance)
        check_number("shield_coef", shield_coef)
        check_number("cost_virtual_weight", cost_virtual_weight)
        if shield_bound not in ("lipschitz", "critic"):
            raise ValueError(f"shield_bound must be 'lipschitz' or 'critic', got {shield_bound!r}")
        if cost_gamma is not None and not 0 <= cost_gamma <= 1:
            raise ValueError(f"cost_gamma must be in [0, 1] or None, got {cost_gamma!r}")
        policy_kwargs = {**(kwargs.pop("policy_kwargs", None) or {}), "cost_critics": True}
        super().__init__(policy, env, policy_kwargs=policy_kwargs, _init_setup_model=False, **kwargs)
        self.lipschitz.give("cost", lipschitz_cost)
        self.lipschitz.give("cost_q", lipschitz_cost_q)
        self.cost_limit = float(cost_limit)
        self.shield = bool(shield)
        self.shield_radius = float(shield_radius)
        self.shield_tolerance = float(shield_tolerance)
        self.shield_coef = float(shield_coef)
        self.shield_bound = shield_bound
        self.lagrangian = bool(lagrangian)
        self.lagrangian_multiplier_init = float(lagrangian_multiplier_init)
        self.lambda_lr = float(lambda_lr)
        self.lambda_optimizer = lambda_optimizer
        self.lagrangian_upper_bound = lagrangian_upper_bound
        self.lambda_update_freq = lambda_update_freq
        self.cost_window = int(cost_window)
        self.cost_gamma = cost_gamma
        self.cost_virtual_weight = float(cost_virtual_weight)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _needs_neighbour_search(self) -> bool:
        return True  # the shield bounds an action by the executed neighbours of its state

    def _setup_model(self) -> None:
        super()._setup_model()
        self.cost_critic = self.policy.cost_critic
        self.cost_critic_target = self.policy.cost_critic_target
        self.lagrange = Lagrange.from_settings(
            self.cost_limit, self.lagrangian_multiplier_init, self.lambda_lr, self.lambda_optimizer,
            self.lagrangian_upper_bound, self.lambda_update_freq,
        ).to(self.device)  # fmt: skip
        # Kept when loading (SB3 restores the attributes before calling _setup_model).
        if getattr(self, "episode_costs", None) is None or self.episode_costs.running.shape != (self.n_envs,):
            self.episode_costs = EpisodeCosts(self.n_envs, self.cost_window)
        # Which stored transitions the shield changed (pairs with the buffer; rebuilt with it).
        self._refused_rows = np.zeros((self.replay_buffer.buffer_size, self.n_envs), dtype=bool)
        self._last_refused = np.zeros(self.n_envs, dtype=bool)
        self._last_certified = np.zeros(self.n_envs, dtype=bool)
        if getattr(self, "shield_counts", None) is None:
            self.shield_counts = {"steps": 0, "refused": 0, "certified": 0, "false_certifications": 0}

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic.optimizer", "lagrange", "lagrange.optimizer"], variables

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_critic_target", "lagrange", "_refused_rows"]

    # ------------------------------------------------------------------ acting
    def _sample_action(
        self, learning_starts: int, action_noise: None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """LSDPG's deterministic action, through the shield once the warm-up is over."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        if not self.shield or self._warming_up(learning_starts):
            return action, buffer_action
        fallback = None if self.initial_policy is None else self.policy.scale_action(self._initial_policy_action())
        buffer_action = self._shield_actions(buffer_action, fallback)
        return self.policy.unscale_action(buffer_action), buffer_action

    def _cost_values(self, observations: Any, actions: th.Tensor) -> th.Tensor:
        """Pessimistic cost-to-go ``max_k Q_c,k(s, a)``, ``(rows, 1)``."""
        return pessimistic_cost(self.cost_critic(observations, actions))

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
        budget = th.as_tensor(remaining_budget(self.cost_limit, self.episode_costs.running), dtype=th.float32)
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

    def _observe_step(self, replay_buffer: Any, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        costs = costs_of(infos)
        self.shield_counts["false_certifications"] += int((self._last_certified & (costs > 0)).sum())
        self._refused_rows[replay_buffer.pos] = self._last_refused
        self._last_refused = np.zeros(self.n_envs, dtype=bool)
        self._last_certified = np.zeros(self.n_envs, dtype=bool)
        self.episode_costs.add(infos, dones)

    # ------------------------------------------------------------------ training
    def _optimizers(self) -> list[th.optim.Optimizer]:
        return [*super()._optimizers(), self.cost_critic.optimizer]

    def _before_updates(self) -> None:
        if self.lagrangian:
            self.lagrange.maybe_update(self.episode_costs.mean(), self.num_timesteps)

    def _update_cost_critics(self, batch: Batch, constants: ConstantsSnapshot) -> Info:
        loss, info = self.cost_critic_loss(batch, constants)
        optimizer_step(self.cost_critic.optimizer, loss)
        return info

    def cost_critic_loss(self, batch: Batch, constants: ConstantsSnapshot) -> tuple[th.Tensor, Info]:
        """Twin cost critics on ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')`` for the real rows
        (:func:`~lipsafe.common.losses.cost_critic_loss`), plus ``cost_virtual_weight`` × the interval loss on
        the virtual rows, whose interval is the reward's with ``c_j`` for ``r_j``, ``L_C`` for ``L_R`` and
        ``L_Qc`` for ``L_Q``."""
        data, rows = batch.samples, batch.critic
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        current = self.cost_critic(rows.observations, rows.actions)
        with th.no_grad():
            next_actions = smoothed_target_actions(
                self.actor_target, rows.next_observations, rows.actions, self.target_policy_noise,
                self.target_noise_clip,
            )  # fmt: skip
            next_costs = self.cost_critic_target(rows.next_observations, next_actions)
        loss = cost_critic_loss(
            tuple(batch.real_part(c) for c in current), data.costs, data.dones,
            tuple(batch.real_part(c) for c in next_costs), cost_gamma,
        )  # fmt: skip
        info = {"train/cost_critic_loss": loss.item()}
        virtual = batch.virtual
        if virtual is None or self.cost_virtual_weight == 0:
            return loss, info
        with th.no_grad():
            next_value = batch.virtual_part(pessimistic_cost(next_costs))
            lower, upper = intervals.virtual_interval(
                virtual._replace(rewards=virtual.costs), next_value, cost_gamma, constants.cost,
                constants.cost_value, constants.delta,
            )  # fmt: skip
        n_used = virtual.use.sum().clamp(min=1.0)
        virtual_loss = sum(
            (intervals.virtual_errors(batch.virtual_part(c), lower, upper, self.virtual_loss, self.interval_mode)
             * virtual.use).sum() / n_used
            for c in current
        )  # fmt: skip
        info["train/virtual_cost_critic_loss"] = virtual_loss.item()
        return loss + self.cost_virtual_weight * virtual_loss, info

    def policy_objective(
        self, batch: Batch, policy_actions: th.Tensor, q_values: th.Tensor
    ) -> tuple[th.Tensor, Info]:
        """TD3-Lag's ``(−Q_r + λ Q_c) / (1 + λ)`` (:func:`~lipsafe.common.losses.lagrangian_actor_loss`, first
        cost critic) ``+ shield_coef · mean over refused rows ‖μ(s) − a_executed‖²``: where the shield
        refused ``μ(s)``, the actor learns the certified action that was executed instead."""
        multiplier = self.lagrange.value if self.lagrangian else 0.0
        with frozen(self.cost_critic):
            cost_values = self.cost_critic.q1_forward(batch.samples.observations, policy_actions)
        loss = lagrangian_actor_loss(q_values, cost_values, multiplier)
        if not (self.shield and self.shield_coef > 0):
            return loss, {}
        data = batch.samples
        slots = data.indices.long().numpy()
        refused = th.as_tensor(self._refused_rows.reshape(-1)[slots], dtype=policy_actions.dtype).unsqueeze(1)
        gap = ((policy_actions - data.actions) ** 2).sum(dim=1, keepdim=True)
        pull = (gap * refused).sum() / refused.sum().clamp(min=1.0)
        return loss + self.shield_coef * pull, {"safety/refused_in_batch": float(refused.mean())}

    @th.no_grad()
    def _update_cost_estimates(self, queried: QueriedRows, ratios: intervals.NeighbourRatios) -> None:
        """Online ``L_C`` and ``L_Qc`` from the neighbour pairs, as for the reward side."""
        near = queried.neighbours
        q_i = self._cost_values(queried.observations, queried.actions)
        q_j = self._cost_values(
            intervals.merge_neighbours(near.observations), near.actions.reshape(-1, near.actions.shape[-1])
        ).reshape(near.mask.shape)
        paired = ratios.use & (ratios.d_sa > 0)
        self.lipschitz.update("cost_q", ((q_i - q_j).abs() / ratios.d_sa)[paired])
        self.lipschitz.update("cost", ((queried.costs - near.costs).abs() / ratios.d_sa)[paired])

    def _target_pairs(self) -> list[tuple[th.nn.Module, th.nn.Module]]:
        return [*super()._target_pairs(), (self.cost_critic, self.cost_critic_target)]

    def _record_train_logs(self, logs: dict[str, list[float]]) -> None:
        super()._record_train_logs(logs)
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
