"""LSDPG: Lipschitz-safe deterministic policy gradient (docs/design.md §5).

TD3 (Fujimoto et al. 2018, https://arxiv.org/abs/1802.09477) without exploration noise, plus what
the Lipschitz regularity of the environment lets an agent learn from the actions it executed in
*other* states: virtual transitions with interval targets for the critic, a proximal pull of the
actor toward the best neighbour action under an interval ordering, a cap on how far one update may
move the executed actions, and an optional monitor that keeps executed actions near the data.

Why this module is long: it is the algorithm class alone — its parameter documentation and argument
checks (about half of it), acting, and the training step. The interval math is in
:mod:`lipsafe.lsdpg.intervals` and the Lipschitz constants in :mod:`lipsafe.lsdpg.constants`.
"""

from __future__ import annotations

import copy
import math
from collections import defaultdict
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any, ClassVar, Literal, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.td3 import TD3
from torch.nn import functional as F
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from lipsafe.buffers import (
    NeighbourDictReplayBuffer,
    NeighbourReplayBuffer,
    NeighbourReplayBufferSamples,
    NeighbourSearch,
)
from lipsafe.ensemble import stack_separate_critics
from lipsafe.finite import CheckedTransitions, NonFinite, check_nonfinite
from lipsafe.lipschitz import neighbour_interval
from lipsafe.lsdpg import intervals
from lipsafe.lsdpg.constants import LipschitzConstants
from lipsafe.lsdpg.cost_aware import CostAware
from lipsafe.lsdpg.intervals import IntervalMode, Observation, VirtualTransitions, cat_obs, map_obs
from lipsafe.lsdpg.policies import CnnPolicy, LSDPGPolicy, MlpPolicy, MultiInputPolicy
from lipsafe.nn import frozen, polyak_update
from lipsafe.observations import is_discrete, is_image, observation_units
from lipsafe.runs import ClassNamedRuns
from lipsafe.validation import check_int, check_number

InitialPolicy = Callable[[np.ndarray | dict[str, np.ndarray]], np.ndarray] | BasePolicy

# Online Lipschitz estimates (and the crossed-interval check) run on every this many neighbour updates.
_ESTIMATE_EVERY = 4
# The empirical actor constant (an extra forward pass) is refreshed every this many updates.
_EMPIRICAL_EVERY = 16
# Actor updates between power-iteration steps of the target networks.
_REFRESH_TARGETS_EVERY = 4
# Halvings of the actor step tried by the max_action_change backtracking before the step is undone.
_MAX_BACKTRACKS = 10


class CriticRows(NamedTuple):
    """The rows one critic pass sees: the real batch, then the virtual transitions (if any)."""

    observations: Observation
    actions: th.Tensor
    next_observations: Observation


@contextmanager
def _acting(module: th.nn.Module):
    """Evaluate ``module`` as it acts (eval mode: no power-iteration step, no dropout), then restore."""
    was_training = module.training
    module.train(False)
    try:
        yield module
    finally:
        module.train(was_training)


class LSDPG(CheckedTransitions, CostAware, ClassNamedRuns, TD3):
    """Lipschitz-safe deterministic policy gradient: TD3 that executes only its deterministic policy.

    Exploration comes from evaluating, in each visited state, the actions already executed in nearby
    states (docs/design.md §5; thesis draft §1.4). For every sampled transition ``i`` and each of its
    ``n_neighbours`` nearest stored transitions ``j`` (state distance ``δ_ij`` in the normalised
    observation space), the *virtual transition* ``(s_i, a_j, r_j, ŝ' = s_i + (s'_j − s_j), done_j)``
    gets the pessimistic target ``y = (r_j − L_R δ) + γ (1 − done_j)(min_k Q'_k(ŝ', μ'(ŝ')) − L_V L_Δs δ)``
    (``interval_mode="optimistic"`` flips both signs), with ``L_V = L_Q (1 + L_π)``. The actor minimises
    ``−Q₁(s, μ(s)) + proximal_coef · ‖μ(s_i) − a*_i‖²`` where ``a*_i`` is the best, under the interval
    ordering, of ``μ(s_i)`` and the neighbour actions with intervals ``Q₁(s_j, a_j) ± L_Q δ_ij``.

    With ``virtual_weight=0``, ``proximal_coef=0``, ``max_action_change=None``, ``safety_radius=None``
    and ``policy_kwargs={"lipschitz_actor": None}`` it is exactly stable-baselines3's TD3 with
    ``action_noise=None`` and ``learning_starts`` of deterministic acting.

    :param policy: ``"MlpPolicy"``, ``"CnnPolicy"`` (image observations), ``"MultiInputPolicy"`` or an
        :class:`LSDPGPolicy` subclass.
    :param env: the environment (Box actions only), or its gymnasium id.
    :param learning_rate: learning rate of actor and critics (a float or a schedule).
    :param buffer_size: replay buffer size.
    :param learning_starts: environment steps before the first update; until then the agent executes
        ``initial_policy`` if given, else its (initial) deterministic actor: never a uniform warm-up.
    :param batch_size: minibatch size of real transitions per update.
    :param tau: polyak coefficient of the target networks.
    :param gamma: discount factor.
    :param train_freq: update every ``train_freq`` steps (or ``(n, "episode")``).
    :param gradient_steps: gradient steps per rollout (``-1``: as many as environment steps).
    :param replay_buffer_class: a :class:`~lipsafe.NeighbourReplayBuffer` subclass; default picks
        ``NeighbourReplayBuffer`` or ``NeighbourDictReplayBuffer`` from the observation space.
    :param replay_buffer_kwargs: extra keyword arguments of the replay buffer (e.g. ``metric_scale``).
    :param optimize_memory_usage: SB3's memory-saving replay buffer layout.
    :param policy_delay: critic updates per actor (and target) update.
    :param target_policy_noise: std of TD3's target smoothing noise (computed, never executed).
    :param target_noise_clip: clip of the target smoothing noise.
    :param n_neighbours: ``K``, neighbours looked up per queried transition.
    :param virtual_batch_size: virtual transitions per update: neighbours are looked up for
        ``ceil(virtual_batch_size / n_neighbours)`` sampled transitions, bounding the extra cost.
    :param neighbour_update_freq: the neighbour terms (virtual transitions, proximal pull) enter every
        ``neighbour_update_freq``-th gradient step (a multiple of ``policy_delay`` lets them ride on the
        actor's updates). The default 4 pays their cost on a quarter of the steps; against 2 it learned
        better on HalfCheetah-v5 and worse on Pendulum-v1 (``benchmarks/results/learning.md``).
    :param virtual_weight: weight of the virtual critic loss (``0``: off).
    :param virtual_loss: ``"interval"`` (default): penalise the critic only where ``Q(s_i, a_j)`` leaves
        the interval between the pessimistic and optimistic targets; ``"target"``: regress it on the
        ``interval_mode`` end (docs/design.md's literal form; see ``benchmarks/results/learning.md``).
    :param neighbour_radius: virtual transitions and neighbour actions farther than this (``δ_ij``,
        normalised units) are not used.
    :param interval_mode: ``"pessimistic"`` (lower-bound targets, safe choice of neighbour action) or
        ``"optimistic"`` (upper bounds: directed exploration).
    :param lipschitz_reward: ``L_R`` (reward per unit of ``d_SA``), or ``"auto"``: online estimate.
    :param lipschitz_delta: ``L_Δs`` (state change ``s' − s`` per unit of ``d_SA``), or ``"auto"``.
    :param lipschitz_q: ``L_Q`` of the critic, or ``"auto"``: the certified bound of spectral-norm
        critics (``policy_kwargs={"critic_spectral_norm": True}``), else an online estimate.
    :param lipschitz_quantile: quantile of the observed ratios that an online estimate tracks.
    :param lipschitz_ema: rate of the exponential moving average of the online estimates.
    :param proximal_coef: weight of the actor's pull toward the best neighbour action (``0``: off).
    :param max_action_change: if set, an actor step that moves some action of the batch by more than
        this (∞-norm, scaled actions in ``[-1, 1]``) is shrunk by halving until it does not.
    :param safety_radius: if set, an action whose ``d_SA`` to every executed neighbour exceeds it is
        moved deterministically toward the nearest executed action until it is inside.
    :param initial_policy: a safe controller executed until ``learning_starts``: a callable from a batch
        of observations (the env's own units, also under ``VecNormalize``) to actions in the env's
        units, or an SB3 policy/model with ``predict``. The actor is then fitted to it by regression on
        the collected data (``initial_policy_fit_steps``) before the first update. For pretrained
        weights, load them instead: ``model.set_parameters("pretrained.zip", exact_match=False)``.
    :param initial_policy_fit_steps: regression steps that fit the actor to ``initial_policy``.
    :param anchor_coef: weight of a pull toward the initial policy in the actor loss,
        ``anchor_coef · mean ‖μ(s) − μ₀(s)‖²`` with ``μ₀`` a frozen copy of the actor as fitted to
        ``initial_policy`` (TD3+BC-style behaviour regularisation: the actor leaves the safe controller
        only where the critic's gain outweighs it). 0 turns it off; needs ``initial_policy``.
    :param cost_limit: per-episode budget of ``info["cost"]``; setting it switches on the cost-aware
        LSDPG (cost critics, shield, multiplier; docs/design.md §5b). ``None``: reward only.
    :param shield: check every executed action against the certified cost bound (``cost_limit`` only).
    :param shield_radius: executed neighbours farther than this (``d_SA``, normalised units) certify
        nothing; a state without one within it has bound ``+∞`` (only the fallback is executed).
    :param shield_tolerance: how much more certified cost-to-go than the fallback's own bound a step may
        have where the episode's budget is spent.
    :param shield_coef: weight of the actor's pull toward the executed action on rows where the shield
        refused ``μ(s)`` (``0``: off).
    :param shield_bound: ``"lipschitz"``: the certified bound ``min_j [Q_c(s_j, a_j) + L_Qc d_SA]``;
        ``"critic"``: the cost critic's own value at ``(s, a)`` (the ablation's plain threshold).
    :param lagrangian: a Lagrange multiplier on the cost critic in the actor loss (as TD3-Lag).
    :param lagrangian_multiplier_init: ``λ`` at the start.
    :param lambda_lr: learning rate of ``λ``'s Adam (stepped once per ``train()`` call).
    :param cost_window: training episodes whose mean cost ``λ`` compares with ``cost_limit``.
    :param cost_gamma: discount of the cost critics (``None``: ``gamma``).
    :param cost_virtual_weight: weight of the cost critics' interval loss on virtual rows. Off (``0``)
        by default: on the safe-improvement ablation it changed neither cost nor return beyond the
        seed spread (``benchmarks/results/safe_improvement_ablation``).
    :param lipschitz_cost: ``L_C`` (cost per unit of ``d_SA``), or ``"auto"``: online estimate.
    :param lipschitz_cost_q: ``L_Qc`` of the cost critic, or ``"auto"``: online estimate (the shield
        certifies nothing until there is one).
    :param nonfinite: a step whose transition has a non-finite observation, action, reward or cost:
        ``"raise"`` (an error naming the step, environment and field) or ``"skip"`` (not stored; counted
        in ``nonfinite_skipped``).
    :param action_noise: refused (must be ``None``): LSDPG never executes a random action.
    :param stats_window_size: episodes averaged by the rollout logger.
    :param tensorboard_log: tensorboard log folder (``None``: no tensorboard).
    :param policy_kwargs: keyword arguments of the policy (``lipschitz_actor``, ``net_arch``, …).
    :param verbose: 0 silent, 1 info, 2 debug.
    :param seed: seed of the random generators (network initialisation, minibatches, target noise).
    :param device: ``"cpu"``, ``"cuda"`` or ``"auto"``.
    :param _init_setup_model: build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: LSDPGPolicy

    def __init__(
        self,
        policy: str | type[LSDPGPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        n_neighbours: int = 4,
        virtual_batch_size: int = 64,
        neighbour_update_freq: int = 4,
        virtual_weight: float = 0.5,
        virtual_loss: Literal["interval", "target"] = "interval",
        neighbour_radius: float = math.inf,
        interval_mode: IntervalMode = "pessimistic",
        lipschitz_reward: float | Literal["auto"] = "auto",
        lipschitz_delta: float | Literal["auto"] = "auto",
        lipschitz_q: float | Literal["auto"] = "auto",
        lipschitz_quantile: float = 0.95,
        lipschitz_ema: float = 0.01,
        proximal_coef: float = 0.1,
        max_action_change: float | None = None,
        safety_radius: float | None = None,
        initial_policy: InitialPolicy | None = None,
        initial_policy_fit_steps: int = 1000,
        anchor_coef: float = 0.0,
        cost_limit: float | None = None,
        shield: bool = True,
        shield_radius: float = 0.5,
        shield_tolerance: float = 0.0,
        shield_coef: float = 1.0,
        shield_bound: Literal["lipschitz", "critic"] = "lipschitz",
        lagrangian: bool = True,
        lagrangian_multiplier_init: float = 0.001,
        lambda_lr: float = 0.0035,
        cost_window: int = 10,
        cost_gamma: float | None = None,
        cost_virtual_weight: float = 0.0,
        lipschitz_cost: float | Literal["auto"] = "auto",
        lipschitz_cost_q: float | Literal["auto"] = "auto",
        nonfinite: NonFinite = "raise",
        action_noise: None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if action_noise is not None:
            raise ValueError(
                "LSDPG never executes a random action, so action_noise must be None (got "
                f"{type(action_noise).__name__}). It explores by evaluating actions executed in nearby "
                "states (virtual_weight, proximal_coef, interval_mode='optimistic'); use stable-baselines3's "
                "TD3 if you want noise."
            )
        if virtual_loss not in ("interval", "target"):
            raise ValueError(f"virtual_loss must be 'interval' or 'target', got {virtual_loss!r}")
        if interval_mode not in ("pessimistic", "optimistic"):
            raise ValueError(f"interval_mode must be 'pessimistic' or 'optimistic', got {interval_mode!r}")
        check_int("n_neighbours", n_neighbours, 1)
        check_int("virtual_batch_size", virtual_batch_size, 0)
        check_int("neighbour_update_freq", neighbour_update_freq, 1)
        check_number("virtual_weight", virtual_weight)
        check_number("proximal_coef", proximal_coef)
        if not (isinstance(neighbour_radius, (int, float)) and neighbour_radius > 0):
            raise ValueError(f"neighbour_radius must be > 0 (math.inf: no limit), got {neighbour_radius!r}")
        check_number("max_action_change", max_action_change, strict=True, allow_none=True)
        check_number("safety_radius", safety_radius, strict=True, allow_none=True)
        constants = LipschitzConstants(
            lipschitz_reward, lipschitz_delta, lipschitz_q, quantile=lipschitz_quantile, ema=lipschitz_ema,
            cost=lipschitz_cost, cost_q=lipschitz_cost_q,
        )  # fmt: skip
        check_number("cost_limit", cost_limit, allow_none=True)
        check_number("shield_radius", shield_radius, strict=True)
        check_number("shield_tolerance", shield_tolerance)
        check_number("shield_coef", shield_coef)
        check_number("cost_virtual_weight", cost_virtual_weight)
        check_int("cost_window", cost_window, 1)
        if shield_bound not in ("lipschitz", "critic"):
            raise ValueError(f"shield_bound must be 'lipschitz' or 'critic', got {shield_bound!r}")
        if cost_gamma is not None and not 0 <= cost_gamma <= 1:
            raise ValueError(f"cost_gamma must be in [0, 1] or None, got {cost_gamma!r}")
        if cost_limit is not None:
            policy_kwargs = {**(policy_kwargs or {}), "cost_critics": True}
        check_number("anchor_coef", anchor_coef)
        if anchor_coef > 0 and initial_policy is None:
            raise ValueError("anchor_coef > 0 pulls the actor toward initial_policy: give initial_policy= as well")
        if initial_policy is not None and not (callable(initial_policy) or hasattr(initial_policy, "predict")):
            raise TypeError(
                "initial_policy must be a callable observations -> actions or have a predict() method, "
                f"got {type(initial_policy).__name__}"
            )
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if replay_buffer_kwargs.get("n_neighbours", n_neighbours) != n_neighbours:
            raise ValueError(
                f"replay_buffer_kwargs['n_neighbours']={replay_buffer_kwargs['n_neighbours']} contradicts "
                f"n_neighbours={n_neighbours}; set n_neighbours only"
            )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=1,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.n_neighbours = int(n_neighbours)
        self.virtual_batch_size = int(virtual_batch_size)
        self.neighbour_update_freq = int(neighbour_update_freq)
        self.virtual_weight = float(virtual_weight)
        self.virtual_loss = virtual_loss
        self.neighbour_radius = float(neighbour_radius)
        self.interval_mode: IntervalMode = interval_mode
        self.lipschitz = constants  # L_R, L_Δs, L_Q (L_C, L_Qc): given, certified or estimated online
        self.cost_limit = None if cost_limit is None else float(cost_limit)
        self.shield = bool(shield)
        self.shield_radius = float(shield_radius)
        self.shield_tolerance = float(shield_tolerance)
        self.shield_coef = float(shield_coef)
        self.shield_bound = shield_bound
        self.lagrangian = bool(lagrangian)
        self.lagrangian_multiplier_init = float(lagrangian_multiplier_init)
        self.lambda_lr = float(lambda_lr)
        self.cost_window = int(cost_window)
        self.cost_gamma = cost_gamma
        self.cost_virtual_weight = float(cost_virtual_weight)
        self.proximal_coef = float(proximal_coef)
        self.max_action_change = max_action_change
        self.safety_radius = safety_radius
        self.initial_policy = initial_policy
        self.initial_policy_fit_steps = int(initial_policy_fit_steps)
        self.anchor_coef = float(anchor_coef)
        self.nonfinite = check_nonfinite(nonfinite)
        self.nonfinite_skipped = 0
        # Executed actions drawn from a random source: LSDPG has none, and SafetyMetricsCallback reads this.
        self.random_actions = 0
        self._initial_policy_fitted = initial_policy is None
        self._actor_empirical: float | None = None  # last lipschitz/actor_empirical
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @property
    def uses_neighbours(self) -> bool:
        """Whether updates look up neighbours (virtual critic targets or the proximal actor term)."""
        return self.virtual_batch_size > 0 and (self.virtual_weight > 0 or self.proximal_coef > 0)

    def _setup_model(self) -> None:
        entries = (
            self.observation_space.spaces.values()
            if isinstance(self.observation_space, spaces.Dict)
            else [self.observation_space]
        )
        for space in entries:
            if is_image(space) and not self.policy_kwargs.get("normalize_images", True):
                raise ValueError(
                    f"LSDPG measures frames ({space}) in SB3's normalised units (pixel / 255); "
                    "normalize_images=False is not supported: leave it True, or pass float frames"
                )
            if not (isinstance(space, spaces.Box) or is_discrete(space)):
                raise TypeError(
                    f"LSDPG needs Box, Discrete, MultiDiscrete or MultiBinary observations (or a Dict of them), "
                    f"got {space}"
                )
        self._obs_units = observation_units(self.observation_space)
        if self.replay_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.replay_buffer_class = NeighbourDictReplayBuffer if dict_obs else NeighbourReplayBuffer
        if issubclass(self.replay_buffer_class, NeighbourSearch):
            self.replay_buffer_kwargs["n_neighbours"] = self.n_neighbours
        elif self.uses_neighbours or self.safety_radius is not None or self.cost_aware:
            raise TypeError(
                f"replay_buffer_class={self.replay_buffer_class.__name__} cannot look up neighbours; use "
                "lipsafe.NeighbourReplayBuffer (the default), lipsafe.NeighbourHerReplayBuffer for hindsight "
                "relabelling, or a subclass, or switch off virtual_weight, proximal_coef, safety_radius and cost_limit"
            )
        super()._setup_model()
        if self.cost_aware:
            self._setup_cost()
        # A loaded anchored model gets the anchor's structure here; its weights come with the policy's.
        self._anchor = self._frozen_actor() if self.anchor_coef > 0 and self._initial_policy_fitted else None

    def _frozen_actor(self) -> th.nn.Module:
        return copy.deepcopy(self.actor).requires_grad_(False)

    def set_parameters(
        self, load_path_or_dict: str | dict[str, Any], exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        if not isinstance(load_path_or_dict, dict):
            _, load_path_or_dict, _ = load_from_zip_file(load_path_or_dict, device=device)
        # A model saved with separate critics loads into batched ones (weights and optimizer moments stacked).
        super().set_parameters(stack_separate_critics(load_path_or_dict, self.policy), exact_match, device)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        # The spectral-norm parametrisation cannot be pickled: the anchor travels as a state dict.
        if self._anchor is not None:
            state_dicts = [*state_dicts, "_anchor"]
        if self.cost_aware:
            state_dicts = [*state_dicts, "cost_critic.optimizer", "lagrange", "lagrange.optimizer"]
        return state_dicts, variables

    def _excluded_save_params(self) -> list[str]:
        # initial_policy is often a lambda (not picklable) and is only needed before the first update.
        return [
            *super()._excluded_save_params(),
            "initial_policy",
            "_anchor",
            "cost_critic",
            "cost_critic_target",
            "lagrange",
            "_refused_rows",
        ]

    def _stored_observation(self) -> np.ndarray | dict[str, np.ndarray]:
        """The last observation in the env's own units (what the replay buffer stores)."""
        return self._last_original_obs if self._vec_normalize_env is not None else self._last_obs

    def _initial_policy_action(self) -> np.ndarray:
        obs = self._stored_observation()
        if hasattr(self.initial_policy, "predict"):
            action, _ = self.initial_policy.predict(obs, deterministic=True)
        else:
            action = self.initial_policy(obs)
        action = np.asarray(action, dtype=np.float32).reshape(self.n_envs, *self.action_space.shape)
        return np.clip(action, self.action_space.low, self.action_space.high)

    def _sample_action(
        self, learning_starts: int, action_noise: None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """The executed action: always deterministic (no uniform warm-up, no noise)."""
        warm_up = self.initial_policy is not None and self.num_timesteps < learning_starts
        if warm_up:
            unscaled_action = self._initial_policy_action()
        else:
            unscaled_action, _ = self.predict(self._last_obs, deterministic=True)
        buffer_action = self.policy.scale_action(unscaled_action)
        if self.safety_radius is not None:
            buffer_action = self._keep_near_data(buffer_action)
        if self.cost_aware and self.shield and not warm_up:
            fallback = None if self.initial_policy is None else self.policy.scale_action(self._initial_policy_action())
            buffer_action = self._shield_actions(buffer_action, fallback)
        return self.policy.unscale_action(buffer_action), buffer_action

    def _keep_near_data(self, actions: np.ndarray) -> np.ndarray:
        """Safety monitor: move actions with ``min_j d_SA > safety_radius`` toward the nearest executed one.

        ``d_SA((s, a), (s_j, a_j)) = ‖s − s_j‖ + ‖a − a_j‖`` over the state neighbours ``j`` of ``s``; the
        action moves on the segment to the ``a_j`` of smallest ``d_SA``, just far enough to be inside
        the radius (all the way to ``a_j`` when ``‖s − s_j‖`` alone exceeds it).
        """
        live = self.replay_buffer.size_live()
        if live == 0:
            return actions
        near = self.replay_buffer.neighbours(
            self._stored_observation(), k=min(self.n_neighbours, live), env=self._vec_normalize_env
        )
        state_gap = near.distances.cpu().numpy().astype(np.float64)
        neighbour_actions = near.actions.cpu().numpy().astype(np.float64)
        action_gap = np.linalg.norm(neighbour_actions - actions[:, None, :], axis=-1)
        nearest = np.argmin(state_gap + action_gap, axis=1)
        rows = np.arange(len(actions))
        outside = (state_gap + action_gap)[rows, nearest] > self.safety_radius
        target = neighbour_actions[rows, nearest]
        slack = np.clip(self.safety_radius - state_gap[rows, nearest], 0.0, None)
        gap = action_gap[rows, nearest]
        step = np.where(outside, 1.0 - slack / np.maximum(gap, 1e-12), 0.0).clip(0.0, 1.0)
        self.logger.record_mean("safety/projected_fraction", float(outside.mean()))
        return (actions + step[:, None] * (target - actions)).astype(actions.dtype)

    def dump_logs(self) -> None:
        self.logger.record("safety/random_actions", self.random_actions)
        super().dump_logs()

    # ------------------------------------------------------------------ constants
    @property
    def lipschitz_estimates(self) -> dict[str, float | None]:
        """Online estimates of ``L_R``, ``L_Δs``, ``L_Q`` (``None`` until neighbours have been seen)."""
        return self.lipschitz.estimates

    def _certified_bound(self, name: str) -> float | None:
        """Certified actor/critic constant (cached: an SVD per layer); ``None`` without a certificate."""
        network = self.actor if name == "actor" else self.critic
        return self.lipschitz.certified(name, network.certified_lipschitz, self._n_updates)

    def _constant(self, name: str) -> float:
        """The ``L`` in use: given by the user, certified (critic with spectral norm), or estimated."""
        spectral_critic = name == "q" and self.policy.critic_spectral_norm
        return self.lipschitz.value(name, (lambda: self._certified_bound("critic")) if spectral_critic else None)

    def _policy_lipschitz(self) -> float:
        """``L_π`` for ``L_V = L_Q (1 + L_π)``: certified for a Lipschitz actor, else the empirical estimate."""
        certified = self._certified_bound("actor") if self.policy.lipschitz_actor is not None else None
        if certified is not None:
            return certified
        return self._actor_empirical if self._actor_empirical is not None else 0.0

    # ------------------------------------------------------------------ training
    def _n_neighbour_queries(self, batch_size: int) -> int:
        if (
            not self.uses_neighbours
            or self._n_updates % self.neighbour_update_freq != 0
            or self.replay_buffer.size_live() < 2
        ):
            return 0
        return min(batch_size, math.ceil(self.virtual_batch_size / self.n_neighbours))

    def _sample(self, batch_size: int, n_queries: int) -> NeighbourReplayBufferSamples:
        """A batch with neighbours for its first ``n_queries`` rows; a buffer without neighbour search
        (allowed when no term needs one, so ``n_queries`` is 0) is sampled as SB3 samples it."""
        if isinstance(self.replay_buffer, NeighbourSearch):
            return self.replay_buffer.sample(batch_size, env=self._vec_normalize_env, n_neighbour_queries=n_queries)
        data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
        return NeighbourReplayBufferSamples(*data[:5])

    def _fit_initial_policy(self, batch_size: int) -> None:
        """Regress the actor on the initial policy's executed actions, so learning starts from it."""
        losses = []
        for _ in range(self.initial_policy_fit_steps):
            data = self._sample(batch_size, 0)
            loss = F.mse_loss(self.actor(data.observations), data.actions)
            self.actor.optimizer.zero_grad()
            loss.backward()
            self.actor.optimizer.step()
            losses.append(loss.item())
        self.actor_target.load_state_dict(self.actor.state_dict())
        self._initial_policy_fitted = True
        if self.anchor_coef > 0:
            self._anchor = self._frozen_actor()
        if losses:
            self.logger.record("train/initial_policy_fit_loss", losses[-1])

    # The interval math lives in lipsafe.lsdpg.intervals; these bind it to this model's constants.
    def _virtual_transitions(self, data: NeighbourReplayBufferSamples, n_queries: int) -> VirtualTransitions:
        return intervals.virtual_transitions(data, n_queries, self.neighbour_radius)

    def virtual_interval(self, virtual: VirtualTransitions, next_values: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:func:`~lipsafe.lsdpg.intervals.virtual_interval` with ``L_V = L_Q (1 + L_π)``."""
        lipschitz_value = self._constant("q") * (1.0 + self._policy_lipschitz())
        return intervals.virtual_interval(
            virtual, next_values, self.gamma, self._constant("reward"), lipschitz_value, self._constant("delta")
        )

    def interval_targets(
        self, virtual: VirtualTransitions, next_values: th.Tensor, mode: IntervalMode | None = None
    ) -> th.Tensor:
        """One end of :meth:`virtual_interval`: ``mode`` ``"pessimistic"`` (lower) or ``"optimistic"``
        (upper), by default ``interval_mode``."""
        lower, upper = self.virtual_interval(virtual, next_values)
        return lower if (mode or self.interval_mode) == "pessimistic" else upper

    def _virtual_errors(self, q_values: th.Tensor, lower: th.Tensor, upper: th.Tensor) -> th.Tensor:
        return intervals.virtual_errors(q_values, lower, upper, self.virtual_loss, self.interval_mode)

    def _best_neighbour_actions(
        self,
        data: NeighbourReplayBufferSamples,
        n_queries: int,
        own_actions: th.Tensor,
        own_q: th.Tensor,
        neighbour_q: th.Tensor,
    ) -> th.Tensor:
        use = intervals.usable_neighbours(data, self.neighbour_radius)
        return intervals.best_neighbour_actions(
            own_actions, own_q, data.neighbour_actions, neighbour_q, data.neighbour_distances, use,
            self._constant("q"), self.interval_mode,
        )  # fmt: skip

    @th.no_grad()
    def _update_lipschitz_estimates(
        self, data: NeighbourReplayBufferSamples, n_queries: int, q_i: th.Tensor, q_j: th.Tensor
    ) -> float:
        """Online ``L_R``, ``L_Δs``, ``L_Q`` from the pairs ``(i, j)`` under ``d_SA``; returns the crossed fraction.

        An interval is *crossed* when the critic's values at ``(s_i, a_i)`` and its neighbours
        contradict ``L_Q`` (McShane–Whitney bounds with ``lower > upper``): reported, never hidden.
        """
        ratios = intervals.neighbour_ratios(data, n_queries, self.neighbour_radius, q_i, q_j, self._obs_units)
        for name in ("reward", "delta", "q"):
            self.lipschitz.update(name, getattr(ratios, name))
        if self.cost_aware:
            self._update_cost_estimates(data, n_queries, ratios.d_sa, ratios.use)
        _, _, crossed = neighbour_interval(
            th.cat([q_i, q_j], dim=1),
            th.cat([th.zeros_like(q_i), ratios.d_sa], dim=1),
            self._constant("q"),
            mask=th.cat([th.ones_like(ratios.use[:, :1]), ratios.use], dim=1),
        )
        return float(crossed.float().mean())

    @th.no_grad()
    def _neighbour_values(self, data: NeighbourReplayBufferSamples, n_queries: int) -> th.Tensor:
        """The neighbours' own values ``Q₁(s_j, a_j)``, ``(n_queries, K)``, from the critic as it is now."""
        return self.critic.q1_forward(
            intervals.merge_neighbours(data.neighbour_observations),
            data.neighbour_actions.reshape(-1, data.neighbour_actions.shape[-1]),
        ).reshape(n_queries, self.n_neighbours)

    def _limit_action_change(self, observations: Observation, old_params: th.Tensor, old_actions: th.Tensor) -> float:
        """Backtrack the actor step until ``max_batch ‖μ_new(s) − μ_old(s)‖_∞ ≤ max_action_change``, measured
        on the actor as it acts (eval mode: the forwards take no power-iteration step, so the backtracking
        compares one function with itself)."""
        new_params = parameters_to_vector(self.actor.parameters()).detach()
        fraction = 1.0
        with th.no_grad(), _acting(self.actor):
            change = float((self.actor(observations) - old_actions).abs().max())
            for _ in range(_MAX_BACKTRACKS):
                if change <= self.max_action_change:
                    return change
                fraction /= 2
                vector_to_parameters(old_params + fraction * (new_params - old_params), self.actor.parameters())
                change = float((self.actor(observations) - old_actions).abs().max())
        if change > self.max_action_change:
            vector_to_parameters(old_params, self.actor.parameters())  # no step is small enough: undo it
            change = 0.0
        return change

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        if not self._initial_policy_fitted:
            self._fit_initial_policy(batch_size)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        if self.cost_aware:
            self._update_lagrange()
        logs: dict[str, list[float]] = defaultdict(list)

        for _ in range(gradient_steps):
            self._n_updates += 1
            n_queries = self._n_neighbour_queries(batch_size)
            data = self._sample(batch_size, n_queries)
            # Virtual transitions ride along the real ones through one forward pass of each network.
            virtual = self._virtual_transitions(data, n_queries) if n_queries and self.virtual_weight > 0 else None
            rows = self._critic_rows(data, virtual)

            # 1. Critic: TD3's clipped double-Q on real transitions, Lipschitz intervals on virtual ones.
            current_q = self.critic(rows.observations, rows.actions)
            if n_queries:
                self._observe_neighbours(data, n_queries, current_q[0][:n_queries].detach(), logs)
            loss = self.critic_loss(data, virtual, rows, current_q, logs)
            self.critic.optimizer.zero_grad()
            loss.backward()
            self.critic.optimizer.step()
            if self.cost_aware:  # the cost critics, the same way
                loss = self.cost_critic_loss(data, virtual, rows, logs)
                self.cost_critic.optimizer.zero_grad()
                loss.backward()
                self.cost_critic.optimizer.step()

            # 2. Delayed actor: DPG plus the pulls toward the best neighbour action and the anchor.
            if self._n_updates % self.policy_delay == 0:
                before = self._actor_before_step(data) if self.max_action_change is not None else None
                loss = self.actor_loss(data, n_queries, logs)
                self.actor.optimizer.zero_grad()
                loss.backward()
                self.actor.optimizer.step()
                if before is not None:
                    logs["safety/max_action_change"].append(self._limit_action_change(data.observations, *before))
                if n_queries and (self._actor_empirical is None or self._n_updates % _EMPIRICAL_EVERY == 0):
                    self._actor_empirical = self._empirical_actor_lipschitz(data, n_queries)
                self._update_targets()
        self._record_train_logs(logs)

    def _critic_rows(self, data: NeighbourReplayBufferSamples, virtual: VirtualTransitions | None) -> CriticRows:
        if virtual is None:
            return CriticRows(data.observations, data.actions, data.next_observations)
        return CriticRows(
            cat_obs(data.observations, virtual.observations),
            th.cat([data.actions, virtual.actions]),
            cat_obs(data.next_observations, virtual.next_observations),
        )

    def critic_loss(
        self,
        data: NeighbourReplayBufferSamples,
        virtual: VirtualTransitions | None,
        rows: CriticRows,
        current_q: tuple[th.Tensor, ...],
        logs: dict[str, list[float]],
    ) -> th.Tensor:
        """``Σ_k MSE(Q_k(s, a), r + γ (1 − d) min_k Q'_k(s', μ'(s') + ε))`` on the real rows, plus
        ``virtual_weight · Σ_k mean_used(err_k)`` on the virtual rows, ``err`` from :meth:`_virtual_errors`
        against :meth:`virtual_interval`. The target smoothing noise ``ε`` is part of the target, never of
        an executed action."""
        batch_size = data.rewards.shape[0]
        with th.no_grad():
            noise = rows.actions.clone().data.normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(rows.next_observations) + noise).clamp(-1, 1)
            next_q = th.cat(self.critic_target(rows.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            target_q = data.rewards + (1 - data.dones) * self.gamma * next_q[:batch_size]
        loss = sum(F.mse_loss(q[:batch_size], target_q) for q in current_q)
        logs["train/critic_loss"].append(loss.item())
        if virtual is None:
            return loss
        with th.no_grad():
            lower, upper = self.virtual_interval(virtual, next_q[batch_size:])
        n_used = virtual.use.sum().clamp(min=1.0)
        errors = [self._virtual_errors(q[batch_size:], lower, upper) for q in current_q]
        virtual_loss = sum((error * virtual.use).sum() / n_used for error in errors)
        logs["train/virtual_critic_loss"].append(virtual_loss.item())
        logs["train/virtual_fraction"].append(float(virtual.use.mean()))
        # How often the interval term acts at all: used rows where the first critic leaves its interval.
        logs["train/virtual_active_fraction"].append(float(((errors[0] > 0).float() * virtual.use).sum() / n_used))
        return loss + self.virtual_weight * virtual_loss

    def actor_loss(self, data: NeighbourReplayBufferSamples, n_queries: int, logs: dict[str, list[float]]) -> th.Tensor:
        """``−mean Q₁(s, μ(s)) + proximal_coef · mean ‖μ(s_i) − a*_i‖² + anchor_coef · mean ‖μ(s) − μ₀(s)‖²``,
        ``a*_i`` from :meth:`_best_neighbour_actions` with both sides of the comparison from the critic
        after its step: ``Q₁(s_i, μ(s_i))`` and the neighbours' ``Q₁(s_j, a_j)``."""
        policy_actions = self.actor(data.observations)
        with frozen(self.critic):  # ∂Q/∂a only: the critic's own gradients would be discarded
            q_values = self.critic.q1_forward(data.observations, policy_actions)
        if self.cost_aware:  # TD3-Lag's Lagrangian objective, and the shield's refusals as lessons
            loss = self._lagrangian_dpg(data.observations, policy_actions, q_values)
            if self.shield and self.shield_coef > 0:
                loss = loss + self.shield_coef * self._shield_pull(data, policy_actions, logs)
        else:
            loss = -q_values.mean()
        if n_queries and self.proximal_coef > 0:
            best = self._best_neighbour_actions(
                data,
                n_queries,
                policy_actions[:n_queries].detach(),
                q_values[:n_queries].detach(),
                self._neighbour_values(data, n_queries),
            )
            proximal = ((policy_actions[:n_queries] - best) ** 2).sum(dim=1).mean()
            logs["train/proximal_loss"].append(proximal.item())
            # How often a neighbour's action beats μ(s_i), i.e. the pull acts at all.
            moved = (best != policy_actions[:n_queries].detach()).any(dim=1)
            logs["train/proximal_active_fraction"].append(float(moved.float().mean()))
            loss = loss + self.proximal_coef * proximal
        if self._anchor is not None:
            with th.no_grad():
                anchor_actions = self._anchor(data.observations)
            anchor = ((policy_actions - anchor_actions) ** 2).sum(dim=1).mean()
            logs["train/anchor_loss"].append(anchor.item())
            loss = loss + self.anchor_coef * anchor
        logs["train/actor_loss"].append(loss.item())
        return loss

    def _observe_neighbours(
        self, data: NeighbourReplayBufferSamples, n_queries: int, q_i: th.Tensor, logs: dict[str, list[float]]
    ) -> None:
        """Refresh the online Lipschitz estimates (every few neighbour updates: they are moving averages)
        and log the crossed-interval fraction and the mean neighbour distance."""
        first = any(self.lipschitz_estimates[name] is None for name in ("reward", "delta", "q"))
        if first or self._n_updates % (_ESTIMATE_EVERY * self.neighbour_update_freq) == 0:
            crossed = self._update_lipschitz_estimates(data, n_queries, q_i, self._neighbour_values(data, n_queries))
            logs["safety/crossed_intervals"].append(crossed)
        logs["knn/mean_distance"].append(float(data.neighbour_distances[data.neighbour_mask].mean()))
        if getattr(self.replay_buffer, "_reduced", False):  # frames, wide vectors: how many answers are proven exact
            logs["knn/exact_fraction"].append(self.replay_buffer.exact_fraction)

    def _actor_before_step(self, data: NeighbourReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        """Parameters and executed-mode actions before the actor step, for :meth:`_limit_action_change`."""
        old_params = parameters_to_vector(self.actor.parameters()).detach().clone()
        with th.no_grad(), _acting(self.actor):
            return old_params, self.actor(data.observations)

    def _update_targets(self) -> None:
        polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        if self.cost_aware:
            self._update_cost_targets()
        polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
        # Power-iteration vectors are buffers, not parameters: the targets update their own
        # (every few actor updates: with tau = 0.005 their weights move slowly).
        if self._n_updates % (_REFRESH_TARGETS_EVERY * self.policy_delay) == 0:
            self.policy.refresh_target_normalisation()
        # Copy running stats, see SB3 GH issue #996
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

    def _record_train_logs(self, logs: dict[str, list[float]]) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logs.items():
            self.logger.record(key, max(values) if key == "safety/max_action_change" else float(np.mean(values)))
        certified = self._certified_bound("actor")
        if certified is not None:
            self.logger.record("lipschitz/actor", certified)
        if self._actor_empirical is not None:
            self.logger.record("lipschitz/actor_empirical", self._actor_empirical)
        if self.uses_neighbours:
            self.logger.record("lipschitz/critic", self._constant("q"))
            for name in ("reward", "delta"):
                estimate = self.lipschitz_estimates[name]
                self.logger.record(f"lipschitz/{name}_estimate", math.nan if estimate is None else estimate)
        self.logger.record("safety/random_actions", self.random_actions)
        if self.cost_aware:
            self._record_cost_logs()

    @th.no_grad()
    def _empirical_actor_lipschitz(self, data: NeighbourReplayBufferSamples, n_queries: int) -> float:
        """Largest ``‖μ(s_i) − μ(s_j)‖ / ‖s_i − s_j‖`` over the neighbour pairs (a lower bound of ``L_π``),
        of the actor as it acts (eval mode: no power-iteration step)."""
        obs_i = map_obs(lambda o: o[:n_queries], data.observations)
        with _acting(self.actor):
            actions = self.actor(cat_obs(obs_i, intervals.merge_neighbours(data.neighbour_observations)))
        actions_i = actions[:n_queries].unsqueeze(1)
        actions_j = actions[n_queries:].reshape(n_queries, self.n_neighbours, -1)
        state_gap = th.linalg.vector_norm(
            intervals.obs_gap(
                map_obs(lambda o: o.unsqueeze(1), obs_i), data.neighbour_observations, 2, self._obs_units
            ),
            dim=-1,
        )
        keep = data.neighbour_mask & (state_gap > 0)
        if not bool(keep.any()):
            return 0.0
        ratios = th.linalg.vector_norm(actions_i - actions_j, dim=-1) / state_gap.clamp(min=1e-12)
        return float(ratios[keep].max())
