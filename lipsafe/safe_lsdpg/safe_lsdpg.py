"""SafeLSDPG: LSDPG with a cost budget — cost critics, a shield on what is executed, and TD3-Lag's
multiplier (docs/design.md §5b).

A subclass of :class:`~lipsafe.LSDPG` that changes only what a cost budget changes: what is executed
(:meth:`SafeLSDPG._sample_action`: the shield), what is recorded of a step (its cost), one more critic
step (the cost critics), the actor's objective (Lagrangian, plus the shield's refusals), the estimates of
the cost constants, the targets, the logs and what is saved. Its certificate is one object, chosen once
in ``_setup_model`` (:mod:`lipsafe.safe_lsdpg.certifiers`: the cost critic's bound,
:class:`~lipsafe.safe_lsdpg.certifiers.CriticShield`, or the margin certificate,
:class:`~lipsafe.safe_lsdpg.certificate.MarginShield`); the shield's formulas are
:mod:`lipsafe.safe_lsdpg.shield`; the multiplier and the losses are shared with TD3-Lag
(:mod:`lipsafe.common.lagrange`, :mod:`lipsafe.common.losses`).
"""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from lipsafe.common.controllers import raw_actions
from lipsafe.common.lagrange import EpisodeCosts, Lagrange, MultiplierSettings
from lipsafe.common.losses import cost_critic_loss, lagrangian_actor_loss, pessimistic_cost
from lipsafe.common.observations import feature_size, is_image, observation_features
from lipsafe.common.renamed import REMOVED, RENAMED, removed_keyword_error, renamed_keyword_error
from lipsafe.common.validation import check_number
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.batch import Batch, QueriedRows
from lipsafe.lsdpg.constants import ConstantsSnapshot
from lipsafe.lsdpg.lsdpg import LSDPG, Info, Logs, optimizer_step
from lipsafe.nn import frozen
from lipsafe.safe_lsdpg.certificate import DEPLOY_START, MarginShield
from lipsafe.safe_lsdpg.certifiers import Certifier, CriticShield
from lipsafe.safe_lsdpg.margin import CertificateBuffer, next_slots
from lipsafe.safe_lsdpg.settings import MarginCertificate, ShieldSettings
from lipsafe.safe_lsdpg.shield import step_fractions


class SafeLSDPG(LSDPG):
    """The cost-aware LSDPG: :class:`~lipsafe.LSDPG` under a per-episode cost budget.

    Each step reports a cost ``c = info["cost"] ≥ 0``, stored beside the reward. On top of LSDPG:

    - twin **cost critics** on ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')`` (TD3-Lag's pessimistic target),
    - a **shield** on every executed action after the warm-up: the actor's action if its certified
      cost-to-go ``U_c(s, a) = min_j [max_k Q_c,k(s_j, a_j) + L_Qc · d_SA]`` over executed neighbours fits
      the allowance, else the largest certified step toward it from the controller's action, else the
      controller's action (:func:`~lipsafe.safe_lsdpg.shield.shield`). Deterministic throughout;
    - the actor's objective is TD3-Lag's ``(−Q_r + λ Q_c) / (1 + λ)`` plus ``shield.coef`` × the pull toward
      the executed action on rows where the shield refused the actor's;
    - ``λ`` is OmniSafe's multiplier (:class:`~lipsafe.common.lagrange.Lagrange`), stepped on the mean
      cost of the last ``multiplier.window`` training episodes against ``cost_limit``.

    The deployed policy (``predict``, ``evaluate_policy``) is, under the margin certificate, what training
    executed: the actor under its certificate, the saved model carrying the data the certificate reads
    (:meth:`predict`, :meth:`save`); ``predict(..., shielded=False)`` is the actor alone.

    :param policy: as :class:`~lipsafe.LSDPG`.
    :param env: as :class:`~lipsafe.LSDPG`; its steps report ``info["cost"]``.
    :param cost_limit: the budget of ``info["cost"]`` summed over one training episode, undiscounted
        (OmniSafe's meaning). The multiplier compares the mean episode cost with it; the shield allows
        an action whose certified cost-to-go fits what is left of it in the running episode
        (:func:`~lipsafe.safe_lsdpg.shield.remaining_budget`).
    :param shield: the shield on every executed action after the warm-up (:class:`~lipsafe.ShieldSettings`,
        or a dict of its fields: ``radius``, ``tolerance``, ``coef``, ``pull``, ``target``, ``steps``).
    :param multiplier: the multiplier's settings, as TD3-Lag's: a :class:`~lipsafe.MultiplierSettings` or a dict
        of its fields (``initial_value``, ``lr``, ``optimizer``, ``upper_bound``, ``update_freq``, ``window``).
    :param cost_gamma: discount of the cost critics (``None``: ``gamma``).
    :param certificate: the margin certificate's settings (:class:`~lipsafe.MarginCertificate`, or a dict of
        its fields, or ``"env"``: the task's documented constants): the shield then executes an action only
        where the data prove its successor's margin ``info["margin"] ≥ 0`` and a way back to the controller
        (:mod:`lipsafe.safe_lsdpg.margin`, docs/design.md §5c), sound before the first violation. Needs
        ``initial_policy``. ``None``: the cost critic's bound.
    :param kwargs: every other keyword is :class:`~lipsafe.LSDPG`'s.
    """

    cost_aware: ClassVar[bool] = True

    def __init__(
        self,
        policy: Any,
        env: Any,
        cost_limit: float = 0.0,
        shield: ShieldSettings | dict[str, Any] | None = None,
        multiplier: MultiplierSettings | dict[str, Any] | None = None,
        cost_gamma: float | None = None,
        certificate: MarginCertificate | dict[str, Any] | Literal["env"] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        flat = next((name for name in kwargs if name in RENAMED or name in REMOVED), None)
        if flat is not None:  # the flat keywords of before are named with what they became
            raise (renamed_keyword_error if flat in RENAMED else removed_keyword_error)(type(self).__name__, flat)
        check_number("cost_limit", cost_limit)
        multiplier = MultiplierSettings.coerce(multiplier)
        shield = ShieldSettings.coerce(shield)
        certificate = MarginCertificate.coerce(certificate)
        if shield.target != "actor" and (certificate is None or not certificate.persistence):
            raise ValueError(
                f"shield target {shield.target!r} learns the value of the shielded system, where the controller keeps "
                "control once it took over: it needs the margin certificate with persistence (certificate='env')"
            )
        if shield.steps is not None and certificate is None:
            raise ValueError(
                "shield steps are the margin certificate's candidates toward the controller: set certificate (e.g. "
                "'env') or leave shield steps None"
            )
        if shield.pull == "uncertified" and certificate is None:
            raise ValueError(
                "shield pull 'uncertified' asks the margin certificate about the actor's actions: set "
                "certificate (e.g. 'env') or use shield={'pull': 'refused'}"
            )
        if cost_gamma is not None and not 0 <= cost_gamma <= 1:
            raise ValueError(f"cost_gamma must be in [0, 1] or None, got {cost_gamma!r}")
        if certificate is not None and kwargs.get("initial_policy") is None:
            raise ValueError(
                "certificate switches on the margin certificate, whose way back starts from the safe "
                "controller's executed trajectories: give initial_policy= as well"
            )
        policy_kwargs = {**(kwargs.pop("policy_kwargs", None) or {}), "cost_critics": True}
        super().__init__(policy, env, policy_kwargs=policy_kwargs, _init_setup_model=False, **kwargs)
        self.cost_limit = float(cost_limit)
        self.shield = shield
        self.multiplier = multiplier
        self.cost_gamma = cost_gamma
        self.certificate = certificate
        self.deployment_data: CertificateBuffer | None = None  # what a loaded model's shield reads (save)
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    def _needs_neighbour_search(self) -> bool:
        return True  # the shield bounds an action by the executed neighbours of its state

    def _setup_model(self) -> None:
        super()._setup_model()
        self.cost_critic = self.policy.cost_critic
        self.cost_critic_target = self.policy.cost_critic_target
        self.lagrange = Lagrange.from_settings(self.cost_limit, self.multiplier).to(self.device)
        # Kept when loading (SB3 restores the attributes before calling _setup_model).
        if getattr(self, "episode_costs", None) is None or self.episode_costs.running.shape != (self.n_envs,):
            self.episode_costs = EpisodeCosts(self.n_envs, self.multiplier.window)
        # Which stored transitions the shield changed is kept in the buffer (its shield_refused column): saved with it.
        self._last_refused = np.zeros(self.n_envs, dtype=bool)
        self._last_proposal = np.full((self.n_envs, *self.action_space.shape), np.nan, dtype=np.float32)
        if getattr(self, "certifier", None) is None:  # kept when loading
            self.certifier: Certifier = (
                CriticShield(self.shield, self.n_envs) if self.certificate is None
                else self._margin_certifier()
            )  # fmt: skip

    def _margin_certifier(self) -> MarginShield:
        self.certificate = self.certificate.resolved(self.env, self.initial_policy)  # "env": the documented constants
        entries = self.observation_space.spaces.values() if isinstance(self.observation_space, spaces.Dict) else [
            self.observation_space
        ]  # fmt: skip
        if any(is_image(space) for space in entries):
            raise ValueError(
                "the margin certificate needs dynamics that are Lipschitz in the observation, and frames are not "
                "(two states can give one frame); use SafeLSDPG without a certificate (certificate=None) on images"
            )
        size = feature_size(self.observation_space)
        dims = self.certificate.dims
        if dims is not None and max(dims) >= size:
            raise ValueError(
                f"certificate dims {list(dims)} name features beyond the observation's {size}; "
                f"give indices in [0, {size})"
            )
        scale = (self.action_space.high - self.action_space.low) / 2.0
        return MarginShield(self.certificate, scale, self.n_envs, step_fractions(self.shield.steps))

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic.optimizer", "lagrange", "lagrange.optimizer"], variables

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_critic_target", "lagrange"]

    def _needs_controller(self) -> bool:  # the shield falls back to it on every refused step
        return True

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        given = self.certificate
        estimated = [name for name in ("transition", "recovery") if given and getattr(given, name) == "auto"]
        if estimated and not getattr(self, "_warned_estimate", False):
            self._warned_estimate = True
            warnings.warn(
                f"the certificate's {' and '.join(estimated)} constants 'auto' are estimated from the data, not "
                "proven: the margin certificate is then an estimate, and training may pay cost where the estimate "
                "is below the true constant; give the constants of your dynamics (docs/guide.md, 'Your own task')",
                stacklevel=2,
            )
        return super()._setup_learn(*args, **kwargs)

    # ------------------------------------------------------------------ acting
    def _sample_action(
        self, learning_starts: int, action_noise: None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """LSDPG's deterministic action, through the shield once the warm-up is over."""
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)
        self._shielded = False
        if self._warming_up(learning_starts):
            if self.certifier.warm_up_refused:  # the controller acted, not the actor: its rows teach what it executed
                self._last_refused = np.full(self.n_envs, True)
            return action, buffer_action
        self._shielded = True
        fallback = None if self.initial_policy is None else self.policy.scale_action(self._initial_policy_action())
        if self.shield.target == "proposed":  # what the actor proposes, where the controller has not kept control
            asked = ~self.certifier.persisting[:, None]
            self._last_proposal = np.where(asked, buffer_action, np.nan).astype(np.float32)
        buffer_action, self._last_refused = self.certifier.act(self, buffer_action, fallback)
        self._last_executed = buffer_action
        return self.policy.unscale_action(buffer_action), buffer_action

    # ------------------------------------------------------------------ deploying
    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: np.ndarray | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        shielded: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The deployed policy: under the margin certificate, what training executed — the actor's action where
        the data prove it, else the largest proven step toward the controller's, else the controller's (for the
        rest of the episode, as in training, or along the replay a step was proven with) — with the networks
        and the data as they are: nothing is learnt or recorded. Without a certificate, the actor alone.

        The shield remembers each episode (who acts, the replay it follows) in the returned ``state``: pass it
        back with ``episode_start``, as for SB3's recurrent policies (``evaluate_policy`` does); a call without
        ``state`` starts every episode afresh. The raw actor is ``shielded=False`` (or ``model.policy.predict``).

        :param observation: as SB3's ``predict`` (one observation or a batch, as the policy sees it: under
            ``VecNormalize``, normalised).
        :param state: the previous call's returned state (``None``: episodes start here).
        :param episode_start: ``(n,)`` where a new episode starts (its memory is reset).
        :param deterministic: the actor is deterministic; kept for SB3's signature.
        :param shielded: ``False``: the actor's action, unshielded.
        :return: the actions, and the shield's memory (``state`` unchanged where unshielded).
        """
        actions, _ = self.policy.predict(observation, deterministic=deterministic)
        if not shielded or not isinstance(self.certifier, MarginShield):
            return actions, state
        if self.initial_policy is None:
            raise ValueError(
                "the deployed shield falls back to the controller, and this model's could not be imported by path: "
                f"{type(self).__name__}.load(path, initial_policy=...), or predict(..., shielded=False) for the "
                "actor alone"
            )
        batch = actions.reshape(-1, *self.action_space.shape)
        n, vectorized = len(batch), batch.shape == actions.shape
        query = observation if vectorized else _batched(observation)
        if self._vec_normalize_env is not None:  # the certificate measures the task's own units, as stored
            query = self._vec_normalize_env.unnormalize_obs(query)
        memory = np.tile(np.asarray(DEPLOY_START, dtype=np.int64), (n, 1)) if state is None else np.array(state)
        if episode_start is not None:
            memory[np.asarray(episode_start, dtype=bool).reshape(-1)] = DEPLOY_START
        executed, memory = self.certifier.deploy(
            self.deployment_buffer, observation_features(self.observation_space, query, n), query,
            self.policy.scale_action(batch).astype(np.float64), self._backup(query).astype(np.float64), memory,
            self._vec_normalize_env, self._backup,
        )  # fmt: skip
        executed = np.clip(self.policy.unscale_action(executed), self.action_space.low, self.action_space.high)
        return executed.astype(actions.dtype).reshape(actions.shape), memory

    @property
    def deployment_buffer(self) -> CertificateBuffer | None:
        """The stored transitions the deployed shield reads: the replay buffer while it holds any, else those a
        loaded model carried (:meth:`save`); ``None``: none (nothing is certified: the controller acts)."""
        live = getattr(self, "replay_buffer", None)
        if live is not None and live.size_live() > 0:
            return live
        return getattr(self, "deployment_data", None)

    def save(self, path: Any, exclude: list[str] | None = None, include: list[str] | None = None) -> None:
        """SB3's ``save``; under the margin certificate the file also carries the transitions its certificate
        reads (the replay buffer's rows written so far, :meth:`~lipsafe.NeighbourReplayBuffer.live_copy`), so
        that the loaded model deploys shielded (:meth:`predict`). About 4 bytes per stored number of each row
        (observation, next observation, action, reward, cost, margin and the certificate's columns), base64
        in the zip's ``data``: ``exclude=["deployment_data"]`` leaves it out."""
        carried = getattr(self, "deployment_data", None)
        buffer = self.deployment_buffer
        if isinstance(self.certifier, MarginShield) and buffer is not None and buffer is not carried:
            self.deployment_data = buffer.live_copy()
        try:
            super().save(path, exclude, include)
        finally:
            self.deployment_data = carried

    def _backup(self, observations: Any) -> np.ndarray:
        """The controller on stored observations (any batch), clipped to the action space as it is executed
        and scaled as the buffer stores actions: what the certificate's backup rollouts simulate."""
        raw = np.asarray(raw_actions(self.initial_policy, observations), dtype=np.float64)
        raw = raw.reshape(-1, *self.action_space.shape)
        return self.policy.scale_action(np.clip(raw, self.action_space.low, self.action_space.high))

    @property
    def shield_counts(self) -> dict[str, int]:
        """Steps through the shield, of which ``refused`` (the actor's action not executed), ``certified``
        (the executed action's bound fits, or, under the margin certificate, it is the controller's from a
        proven state) and ``false_certifications`` (certified, yet the step cost); under the margin
        certificate also ``margin_certified`` / ``recoverable`` (the actor's action passed each check),
        ``fallback`` (the controller's action, nothing else certified), ``uncertified``, ``replayed`` (a
        stored action of a replayed way back, ``certificate.replay``) and ``replays_lost`` (a replay whose rows the
        buffer overwrote before it ran). A refused step
        can be certified (a step toward the controller's action was), so refused + certified can exceed steps."""
        return self.certifier.counts

    def _cost_values(self, observations: Any, actions: th.Tensor) -> th.Tensor:
        """Pessimistic cost-to-go ``max_k Q_c,k(s, a)``, ``(rows, 1)``."""
        return pessimistic_cost(self.cost_critic(observations, actions))

    def _cost_lipschitz(self) -> float | None:
        """``L_Qc`` for the shield: given, or the online estimate (``None`` before there is one)."""
        given = self.constants.given["cost_q"]
        return float(given) if given != "auto" else self.constants.estimates["cost_q"]

    def _buffer_columns(self) -> dict[str, tuple[Any, ...]]:
        # Which stored transitions the shield changed (the actor is pulled on them), and the certificate's own.
        columns = {**super()._buffer_columns(), "shield_refused": (bool, False), **self.certifier.columns}
        if self.shield.target == "proposed":  # the actor's proposal beside the executed action
            columns["proposals"] = (np.float32, np.nan, self.action_space.shape)
        return columns

    def _observe_step(self, replay_buffer: ReplayBuffer, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        super()._observe_step(replay_buffer, dones, infos)
        self.certifier.observe(self, dones, infos, self._shielded)
        replay_buffer.shield_refused[replay_buffer.pos] = self._last_refused
        self._last_refused = np.zeros(self.n_envs, dtype=bool)
        if self.shield.target == "proposed":  # NaN: the actor was not asked (the warm-up, the controller's run)
            replay_buffer.proposals[replay_buffer.pos] = self._last_proposal
            self._last_proposal = np.full_like(self._last_proposal, np.nan)
        self.episode_costs.add(infos, dones)

    def _end_episodes(self, indices: np.ndarray) -> None:
        super()._end_episodes(indices)
        self.episode_costs.drop(indices)
        self.certifier.end_unmeasured(indices)

    def _close_episodes(self, indices: np.ndarray) -> None:
        super()._close_episodes(indices)
        self.episode_costs.close(indices)
        self.certifier.end_unmeasured(indices)  # a way back whose end was not measured proves nothing

    # ------------------------------------------------------------------ training
    def _optimizers(self) -> list[th.optim.Optimizer]:
        return [*super()._optimizers(), self.cost_critic.optimizer]

    def _before_updates(self) -> None:
        self.lagrange.maybe_update(self.episode_costs.mean(), self.num_timesteps)

    def _multiplier(self) -> float:
        """``λ`` of the actor loss."""
        return self.lagrange.value

    def _update_cost_critics(self, batch: Batch, constants: ConstantsSnapshot) -> Info:
        loss, info = self.cost_critic_loss(batch, constants)
        optimizer_step(self.cost_critic.optimizer, loss)
        return info

    def cost_critic_loss(self, batch: Batch, constants: ConstantsSnapshot) -> tuple[th.Tensor, Info]:
        """Twin cost critics on ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')`` for the real rows
        (:func:`~lipsafe.common.losses.cost_critic_loss`)."""
        data, rows = batch.samples, batch.critic
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma
        current = self.cost_critic(rows.observations, rows.actions)
        with th.no_grad():
            next_costs = self.cost_critic_target(rows.next_observations, self._next_actions(batch))
        loss = cost_critic_loss(
            tuple(batch.real_part(c) for c in current), data.costs, data.dones,
            tuple(batch.real_part(c) for c in next_costs), cost_gamma,
        )  # fmt: skip
        return loss, {"train/cost_critic_loss": loss.detach()}

    @th.no_grad()
    def _next_actions(self, batch: Batch) -> th.Tensor:
        """TD3's smoothed ``μ'(s')``; with ``shield.target="executed"``, on the real rows where the shield had handed
        control over (the row or the next one not the actor's: under persistence the controller, or a replay,
        acts from there on), the action executed next instead — stored, or the controller's at an episode's
        last row — so that the critics learn the value of the shielded system, not of an actor it never runs."""
        actions = super()._next_actions(batch)
        if self.shield.target == "actor":
            return actions
        if batch.executed_next is None:  # the reward and the cost critics ask of one batch
            batch.executed_next = self._executed_next(batch.slots)
        handed, executed = batch.executed_next
        real = actions[: batch.size]
        real[th.as_tensor(handed)] = th.as_tensor(executed[handed], dtype=real.dtype)
        return actions

    def _sample_batch(self, batch_size: int) -> Batch:
        """LSDPG's rows; with ``shield.target="proposed"`` the critics' action on each real row where the actor was
        asked is its stored proposal (the shielded system's action), the executed one elsewhere."""
        batch = super()._sample_batch(batch_size)
        if self.shield.target != "proposed":
            return batch
        proposals, asked = self._proposals_at(batch.slots)
        actions = batch.critic.actions.clone()
        actions[: batch.size][th.as_tensor(asked)] = th.as_tensor(proposals[asked], dtype=actions.dtype)
        batch.critic = batch.critic._replace(actions=actions)
        return batch

    def _proposals_at(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The stored proposals at ``slots`` (``target="proposed"``), ``(n, A)``, and where the actor was asked."""
        proposals = self.replay_buffer.proposals.reshape(-1, *self.action_space.shape)[slots]
        return proposals, ~np.isnan(proposals).any(axis=1)

    def _executed_next(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For stored ``slots``: whether the shield had handed control over (the row, or the one after it in its
        episode, not the actor's; with ``target="proposed"``, the actor not asked at the next row: its proposals
        are the critics' actions wherever it was), and the action executed after each (scaled; the controller's
        at its successor where the row is its episode's last)."""
        buffer = self.replay_buffer
        following = next_slots(buffer, slots)
        refused = buffer.shield_refused.reshape(-1)
        if self.shield.target == "proposed":  # the shielded system's next action is the actor's where it is asked
            _, asked_next = self._proposals_at(np.maximum(following, 0))
            handed = np.where(following >= 0, ~asked_next, refused[slots])
        else:
            handed = refused[slots] | np.where(following >= 0, refused[np.maximum(following, 0)], False)
        stored = buffer.actions.reshape(-1, buffer.actions.shape[-1])[np.maximum(following, 0)]
        executed = np.where((following >= 0)[:, None], stored, 0.0)
        last = handed & (following < 0)
        if last.any():  # the episode's last stored row: the controller would act next
            executed[last] = self._backup(buffer.stored_observations(slots[last], successor=True))
        return handed, executed

    def policy_objective(self, batch: Batch, policy_actions: th.Tensor, q_values: th.Tensor) -> tuple[th.Tensor, Info]:
        """TD3-Lag's ``(−Q_r + λ Q_c) / (1 + λ)`` (:func:`~lipsafe.common.losses.lagrangian_actor_loss`, first
        cost critic) ``+ shield.coef · mean over refused rows ‖μ(s) − a_executed‖²``: where the shield
        refused ``μ(s)``, the actor learns the certified action that was executed instead.

        Under the margin certificate a refused row teaches *only* that: the Lagrangian term is averaged over
        the rows whose own action was executed. Where every proposal is refused, the critic has never seen
        the actor's actions, and its gradient there is extrapolation (measured: the actor fell from the
        controller's 189 to 166 on ConstrainedPendulum-v1, docs/results.md)."""
        multiplier = self._multiplier()
        with frozen(self.cost_critic):
            cost_values = self.cost_critic.q1_forward(batch.samples.observations, policy_actions)
        if self.shield.coef == 0:
            return lagrangian_actor_loss(q_values, cost_values, multiplier), {}
        data = batch.samples
        refused = self.certifier.pulled_rows(self, batch.slots, policy_actions)
        if refused is None:  # the rows the shield refused when they were executed
            refused = self.replay_buffer.shield_refused.reshape(-1)[batch.slots]
        refused = th.as_tensor(refused, dtype=policy_actions.dtype).unsqueeze(1)
        executed = (1.0 - refused) if self.certifier.pull_only_where_refused else None
        loss = lagrangian_actor_loss(q_values, cost_values, multiplier, executed)
        gap = ((policy_actions - data.actions) ** 2).sum(dim=1, keepdim=True)
        pull = (gap * refused).sum() / refused.sum().clamp(min=1.0)
        return loss + self.shield.coef * pull, {"safety/refused_in_batch": refused.mean()}

    @th.no_grad()
    def _update_cost_estimates(self, queried: QueriedRows, ratios: intervals.NeighbourRatios) -> None:
        """Online ``L_C`` and ``L_Qc`` from the neighbour pairs, as for the reward side."""
        near = queried.neighbours
        q_i = self._cost_values(queried.observations, queried.actions)
        q_j = self._cost_values(
            intervals.merge_neighbours(near.observations), near.actions.reshape(-1, near.actions.shape[-1])
        ).reshape(near.mask.shape)
        paired = ratios.use & (ratios.d_sa > 0)
        self.constants.update("cost_q", ((q_i - q_j).abs() / ratios.d_sa)[paired])

    def _target_pairs(self) -> list[tuple[th.nn.Module, th.nn.Module]]:
        return [*super()._target_pairs(), (self.cost_critic, self.cost_critic_target)]

    def _record_train_logs(self, logs: Logs) -> None:
        super()._record_train_logs(logs)
        counts = self.shield_counts
        steps = max(counts["steps"], 1)
        self.logger.record("train/lagrange_multiplier", self._multiplier())
        self.logger.record("safety/shield_fraction", counts["refused"] / steps)
        self.logger.record("safety/certified_fraction", counts["certified"] / steps)
        self.logger.record("safety/false_certifications", counts["false_certifications"])
        self.certifier.record(self.logger, steps)
        estimate = self._cost_lipschitz()
        self.logger.record("lipschitz/cost_critic", float("nan") if estimate is None else estimate)
        mean_cost = self.episode_costs.mean()
        if mean_cost is not None:
            self.logger.record("rollout/ep_cost_mean", mean_cost)


def _batched(observation: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | dict[str, np.ndarray]:
    """One observation as a batch of one."""
    if isinstance(observation, dict):
        return {key: np.asarray(value)[None] for key, value in observation.items()}
    return np.asarray(observation)[None]
