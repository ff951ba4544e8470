"""LSDPG: Lipschitz-safe deterministic policy gradient (docs/design.md §5).

TD3 (Fujimoto et al. 2018, https://arxiv.org/abs/1802.09477) without exploration noise, plus what
the Lipschitz regularity of the environment lets an agent learn from the actions it executed in
*other* states: virtual transitions with interval targets for the critic, a proximal pull of the
actor toward the best neighbour action under an interval ordering, a cap on how far one update may
move the executed actions, and an optional monitor that keeps executed actions near the data.

Why this module is long: it is the algorithm class alone — its parameter documentation and argument
checks (about a third of it), acting, and the training step, whose named parts (:meth:`LSDPG.train`,
:meth:`LSDPG.critic_loss`, :meth:`LSDPG.actor_loss`) read top to bottom. The rows of an update are
:class:`~lipsafe.lsdpg.batch.Batch`, the interval math is :mod:`lipsafe.lsdpg.intervals`, the constants
:mod:`lipsafe.lsdpg.constants`; the cost-aware learner is :class:`~lipsafe.SafeLSDPG`.
"""

from __future__ import annotations

import difflib
import inspect
import math
from collections import defaultdict
from contextlib import contextmanager
from typing import Any, ClassVar, Literal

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

from lipsafe.common.buffers import (
    NeighbourDictReplayBuffer,
    NeighbourReplayBuffer,
    NeighbourReplayBufferSamples,
    Neighbours,
    NeighbourSearch,
)
from lipsafe.common.controllers import (
    Controller,
    controller_path,
    import_controller,
)
from lipsafe.common.cost_buffers import CostStorage
from lipsafe.common.ensemble import stack_separate_critics
from lipsafe.common.finite import CheckedTransitions, NonFinite, check_nonfinite
from lipsafe.common.losses import clipped_double_q_loss, smoothed_target_actions
from lipsafe.common.observations import is_discrete, is_image, observation_units
from lipsafe.common.precision import MatmulPrecision, check_precision, matmul_precision
from lipsafe.common.renamed import (
    COST_AWARE_FIELDS,
    COST_AWARE_GROUPS,
    REMOVED,
    RENAMED,
    removed_keyword_error,
    renamed_keyword_error,
)
from lipsafe.common.runs import ClassNamedRuns
from lipsafe.common.validation import check_number
from lipsafe.lipschitz import neighbour_interval
from lipsafe.lsdpg import exploration, intervals
from lipsafe.lsdpg.batch import Batch, QueriedRows
from lipsafe.lsdpg.constants import ConstantsSnapshot, LipschitzConstants
from lipsafe.lsdpg.intervals import Observation, cat_obs, map_obs
from lipsafe.lsdpg.policies import CnnPolicy, LSDPGPolicy, MlpPolicy, MultiInputPolicy
from lipsafe.lsdpg.settings import (
    ControllerLike,
    InitialPolicy,
    LipschitzSettings,
    NeighbourSettings,
    OptimisticExploration,
)
from lipsafe.nn import ScaledTanh, frozen, polyak_update

# Logged values stay tensors through the updates (no host synchronisation inside one); read after them.
Logs = dict[str, list[float | th.Tensor]]
Info = dict[str, float | th.Tensor]

# Online Lipschitz estimates (and the crossed-interval check) run on every this many neighbour updates.
_ESTIMATE_EVERY = 4
# The empirical actor constant (an extra forward pass) is refreshed every this many updates.
_EMPIRICAL_EVERY = 16
# Actor updates between power-iteration steps of the target networks.
_REFRESH_TARGETS_EVERY = 4
# Halvings of the actor step tried by the max_action_change backtracking before the step is undone.
_MAX_BACKTRACKS = 10


@contextmanager
def _acting(module: th.nn.Module):
    """Evaluate ``module`` as it acts (eval mode: no power-iteration step, no dropout), then restore."""
    was_training = module.training
    if not was_training:  # acting already (collect_rollouts sets eval mode): no walk over the submodules
        yield module
        return
    module.train(False)
    try:
        yield module
    finally:
        module.train(was_training)


def optimizer_step(optimizer: th.optim.Optimizer, loss: th.Tensor) -> None:
    """``zero_grad``, ``backward``, ``step``: one gradient step of ``loss``."""
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def _record(logs: Logs, info: Info) -> None:
    for key, value in info.items():
        logs[key].append(value)


def _read(values: list[float | th.Tensor]) -> list[float]:
    """Logged values as numbers: the tensors in one transfer."""
    tensors = [value for value in values if isinstance(value, th.Tensor)]
    numbers = [float(value) for value in values if not isinstance(value, th.Tensor)]
    if len(tensors) == 1:  # train(1): one update per call, as an environment step asks
        return [*numbers, tensors[0].item()]
    return numbers + (th.stack(tensors).double().cpu().tolist() if tensors else [])


class LSDPG(CheckedTransitions, ClassNamedRuns, TD3):
    """Lipschitz-safe deterministic policy gradient: TD3 that executes only its deterministic policy.

    Exploration comes from evaluating, in each visited state, the actions already executed in nearby
    states (docs/design.md §5; thesis draft §1.4). For every sampled transition ``i`` and each of its
    ``n_neighbours`` nearest stored transitions ``j`` (state distance ``δ_ij`` in the normalised
    observation space), the *virtual transition* ``(s_i, a_j, r_j, ŝ' = s_i + (s'_j − s_j), done_j)``
    gets the pessimistic target ``y = (r_j − L_R δ) + γ (1 − done_j)(min_k Q'_k(ŝ', μ'(ŝ')) − L_V L_Δs δ)``
    (``neighbours={"interval_mode": "optimistic"}`` flips both signs), with ``L_V = L_Q (1 + L_π)``. The actor minimises
    ``−Q₁(s, μ(s)) + proximal_coef · ‖μ(s_i) − a*_i‖²`` where ``a*_i`` is the best, under the interval
    ordering, of ``μ(s_i)`` and the neighbour actions with intervals ``Q₁(s_j, a_j) ± L_Q δ_ij``.

    With ``virtual_weight=0``, ``proximal_coef=0``, ``max_action_change=None``, ``safety_radius=None``
    and ``policy_kwargs={"lipschitz_actor": None}`` it is exactly stable-baselines3's TD3 with
    ``action_noise=None`` and ``learning_starts`` of deterministic acting. A cost budget, the shield and
    the multiplier are :class:`~lipsafe.SafeLSDPG`'s.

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
    :param neighbours: which stored transitions an update reads near each sampled one and how many
        (:class:`~lipsafe.NeighbourSettings`, or a dict of its fields: ``k``, ``virtual_batch_size``,
        ``update_freq``, ``radius``, ``virtual_loss``, ``interval_mode``: ``"optimistic"`` for upper-bound
        targets, directed exploration).
    :param virtual_weight: weight of the virtual critic loss (``0``: off).
    :param lipschitz: the Lipschitz constants ``L_R``, ``L_Δs``, ``L_Q``, each given or ``"auto"``
        (:class:`~lipsafe.LipschitzSettings`, or a dict of its fields; ``None``: every one ``"auto"``).
    :param proximal_coef: weight of the actor's pull toward the best neighbour action (``0``: off).
    :param max_action_change: if set, an actor step that moves some action of the batch by more than
        this (∞-norm, scaled actions in ``[-1, 1]``) is shrunk by halving until it does not.
    :param safety_radius: if set, an action whose ``d_SA`` to every executed neighbour exceeds it is
        moved deterministically toward the nearest executed action until it is inside.
    :param initial_policy: a safe controller executed until ``learning_starts``, the actor then fitted to it
        before the first update: a callable from a batch of observations (the env's own units, also under
        ``VecNormalize``) to actions in the env's units, an SB3 policy/model with ``predict``, or a
        :class:`~lipsafe.InitialPolicy` (or a dict of its fields: ``policy``, ``fit_steps``, ``bounds``). For
        pretrained weights, load them instead: ``model.set_parameters("pretrained.zip", exact_match=False)``.
    :param saturation_coef: weight of ``saturation_coef · mean ‖u‖²`` in the actor loss, ``u`` the input of the
        actor's final ``tanh`` (the pre-activation regulariser of SAC's original implementation). A saturated
        ``tanh`` passes no gradient: an actor driven to ``±1`` everywhere (the optimism's extrapolation on
        MountainCarContinuous-v0) stays there, deaf to the critic; the penalty's gradient does not vanish.
        ``0`` (the default) turns it off.
    :param exploration: which action is executed after the warm-up: ``"actor"``, ``μ(s)``, deterministic
        policy gradient's own; ``"optimistic"`` (or a :class:`~lipsafe.OptimisticExploration`, or a dict of its
        fields: ``optimism``, ``decay``, ``step``): the maximiser of an optimistic bound over a deterministic
        candidate set, its novelty bonus propagated through the critics' targets (docs/design.md §5d).
        ``predict`` stays ``μ(s)``.
    :param nonfinite: a step whose transition has a non-finite observation, action, reward or cost:
        ``"raise"`` (an error naming the step, environment and field) or ``"skip"`` (not stored; counted
        in ``nonfinite_skipped``).
    :param matmul_precision: ``torch.set_float32_matmul_precision`` inside the gradient steps only, restored
        after them (acting, ``predict`` and the certified bounds stay full float32; so do the spectral
        norms' estimates). ``"medium"`` runs the products in bfloat16 with float32 accumulation — 2-4× faster
        products on a CPU with AMX/AVX512-BF16 or a GPU with tensor cores, relative error ≈ 2·10⁻³
        (:mod:`lipsafe.common.precision`; measured in docs/results.md).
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
    # Whether the class takes a cost budget (SafeLSDPG): LSDPG refuses the cost keywords, naming it.
    cost_aware: ClassVar[bool] = False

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
        neighbours: NeighbourSettings | dict[str, Any] | None = None,
        virtual_weight: float = 0.5,
        lipschitz: LipschitzSettings | dict[str, Any] | None = None,
        proximal_coef: float = 0.1,
        max_action_change: float | None = None,
        safety_radius: float | None = None,
        initial_policy: InitialPolicy | dict[str, Any] | ControllerLike | None = None,
        saturation_coef: float = 0.0,
        exploration: OptimisticExploration | dict[str, Any] | Literal["actor", "optimistic"] = "actor",
        nonfinite: NonFinite = "raise",
        matmul_precision: MatmulPrecision = "highest",
        action_noise: None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **unknown: Any,
    ):
        _refuse_unknown(type(self), unknown)
        if action_noise is not None:
            raise ValueError(
                "LSDPG never executes a random action, so action_noise must be None (got "
                f"{type(action_noise).__name__}). It explores by evaluating actions executed in nearby "
                "states (virtual_weight, proximal_coef, exploration='optimistic'); use stable-baselines3's TD3 if you "
                "want noise."
            )
        neighbours = NeighbourSettings.coerce(neighbours)
        lipschitz = LipschitzSettings.coerce(lipschitz)
        if not self.cost_aware and lipschitz.cost_q != "auto":
            raise TypeError(
                f"{type(self).__name__} has no cost budget, so no cost critic: lipschitz.cost_q is lipsafe.SafeLSDPG's"
            )
        initial = InitialPolicy.coerce(initial_policy)
        check_number("virtual_weight", virtual_weight)
        check_number("proximal_coef", proximal_coef)
        check_number("max_action_change", max_action_change, strict=True, allow_none=True)
        check_number("safety_radius", safety_radius, strict=True, allow_none=True)
        check_number("saturation_coef", saturation_coef)
        replay_buffer_kwargs = dict(replay_buffer_kwargs or {})
        if replay_buffer_kwargs.get("n_neighbours", neighbours.k) != neighbours.k:
            raise ValueError(
                f"replay_buffer_kwargs['n_neighbours']={replay_buffer_kwargs['n_neighbours']} contradicts "
                f"neighbours.k={neighbours.k}; set neighbours={{'k': ...}} only"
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
        self.neighbours = neighbours
        self.virtual_weight = float(virtual_weight)
        self.lipschitz = lipschitz
        # L_R, L_Δs, L_Q (L_C, L_Qc): given, certified or estimated online
        self.constants = LipschitzConstants(
            lipschitz.reward, lipschitz.delta, lipschitz.q, lipschitz.quantile, lipschitz.ema, lipschitz.cost_q
        )
        self.proximal_coef = float(proximal_coef)
        self.max_action_change = max_action_change
        self.safety_radius = safety_radius
        self.initial_policy = None if initial is None else initial.policy
        # Saved with the model in its place (the controller itself is not pickled): load imports it again.
        self.initial_policy_path = controller_path(self.initial_policy)
        self._had_initial_policy = initial is not None
        self.initial_policy_fit_steps = 1000 if initial is None else initial.fit_steps
        self.initial_policy_bounds = "clip" if initial is None else initial.bounds
        self.saturation_coef = float(saturation_coef)
        self.exploration = OptimisticExploration.coerce(exploration)
        self._last_candidates: tuple[th.Tensor, th.Tensor] | None = None  # the optimistic candidates, scored
        self._last_executed: np.ndarray | None = None  # the action just executed (scaled)
        self._last_neighbours: Neighbours | None = None  # the current states' neighbours, if acting looked them up
        self.nonfinite = check_nonfinite(nonfinite)
        self.matmul_precision = check_precision(matmul_precision)
        self.nonfinite_skipped = 0
        # Executed actions drawn from a random source: LSDPG has none, and SafetyMetricsCallback reads this.
        self.random_actions = 0
        self._initial_policy_fitted = initial is None
        self._actor_empirical: float | None = None  # last lipschitz/actor_empirical
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup
    @property
    def uses_neighbours(self) -> bool:
        """Whether updates look up neighbours (virtual critic targets or the proximal actor term)."""
        return self.neighbours.virtual_batch_size > 0 and (self.virtual_weight > 0 or self.proximal_coef > 0)

    def _needs_neighbour_search(self) -> bool:
        """Whether acting or learning queries the buffer for neighbours (the buffer must be able to)."""
        return self.uses_neighbours or self.safety_radius is not None or self.exploration is not None

    def _setup_model(self) -> None:
        if self.initial_policy is None and getattr(self, "initial_policy_path", None):  # a loaded model's controller
            self.initial_policy = import_controller(self.initial_policy_path)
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
            self.replay_buffer_kwargs["n_neighbours"] = self.neighbours.k
        elif self._needs_neighbour_search():
            raise TypeError(
                f"replay_buffer_class={self.replay_buffer_class.__name__} cannot look up neighbours; use "
                "lipsafe.NeighbourReplayBuffer (the default), lipsafe.NeighbourHerReplayBuffer for hindsight "
                "relabelling, or a subclass, or switch off virtual_weight, proximal_coef and safety_radius"
            )
        super()._setup_model()

    def set_parameters(
        self, load_path_or_dict: str | dict[str, Any], exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        if not isinstance(load_path_or_dict, dict):
            _, load_path_or_dict, _ = load_from_zip_file(load_path_or_dict, device=device)
        # A model saved with separate critics loads into batched ones (weights and optimizer moments stacked).
        super().set_parameters(stack_separate_critics(load_path_or_dict, self.policy), exact_match, device)
        self.constants.forget_certificates(loading=True)

    def _excluded_save_params(self) -> list[str]:
        # initial_policy is often a lambda (not picklable): it travels as initial_policy_path where it can.
        return [*super()._excluded_save_params(), "initial_policy", "_controller"]

    # ------------------------------------------------------------------ acting
    def _stored_observation(self) -> np.ndarray | dict[str, np.ndarray]:
        """The last observation in the env's own units (what the replay buffer stores)."""
        return self._last_original_obs if self._vec_normalize_env is not None else self._last_obs

    def _initial_policy_action(self) -> np.ndarray:
        """The controller's actions for the last observations, checked (:mod:`lipsafe.common.controllers`)."""
        if getattr(self, "_controller", None) is None or self._controller.controller is not self.initial_policy:
            self._controller = Controller(
                self.initial_policy, self.action_space, self.n_envs, self.initial_policy_bounds
            )
        return self._controller(self._stored_observation())

    def _needs_controller(self) -> bool:
        """Whether learning from here on calls ``initial_policy`` (the warm-up, the optimistic candidates)."""
        return self.num_timesteps < self.learning_starts or self.exploration is not None

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        if self.initial_policy is None and getattr(self, "_had_initial_policy", False) and self._needs_controller():
            name = type(self).__name__
            raise ValueError(
                f"this {name} was trained with an initial_policy that cannot be imported by path (a lambda, a local "
                f"function or a model), so it was not saved, and learning on needs it: pass it again, "
                f"{name}.load(path, env, initial_policy=...)"
            )
        out = super()._setup_learn(*args, **kwargs)
        if isinstance(self.replay_buffer, CostStorage):  # a new or a loaded buffer: the columns this learner writes
            self.replay_buffer.annotate(self._buffer_columns())
        if self._warming_up(self.learning_starts):  # the controller's contract, on the first observation,
            self._initial_policy_action()  # before anything is executed
        return out

    def _warming_up(self, learning_starts: int) -> bool:
        """Whether the initial policy is executed (before ``learning_starts``, when there is one)."""
        return self.initial_policy is not None and self.num_timesteps < learning_starts

    def _sample_action(
        self, learning_starts: int, action_noise: None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """The executed action: always deterministic (no uniform warm-up, no noise)."""
        if self._warming_up(learning_starts):
            unscaled_action = self._initial_policy_action()
        else:
            unscaled_action, _ = self.policy.predict(self._last_obs, deterministic=True)  # the actor, never a shield
        buffer_action = self.policy.scale_action(unscaled_action)
        if not np.isfinite(buffer_action).all():  # a NaN weight: never execute what it computes
            raise ValueError(
                f"the actor returned a non-finite action at step {self.num_timesteps}: refused, it would be executed "
                "(its weights are not finite; nonfinite='raise' keeps non-finite data out of the buffer)"
            )
        self._last_candidates = self._last_neighbours = None
        if self.exploration is not None and not self._warming_up(learning_starts):
            candidates, values = self._optimistic_candidates(buffer_action)
            self._last_candidates = candidates, values
            best = values.argmax(dim=1)
            buffer_action = candidates[th.arange(len(best)), best].cpu().numpy().astype(buffer_action.dtype)
        if self.safety_radius is not None:
            buffer_action = self._keep_near_data(buffer_action)
        self._last_executed = buffer_action
        return self.policy.unscale_action(buffer_action), buffer_action

    def _buffer_columns(self) -> dict[str, tuple[Any, ...]]:
        """The columns this learner writes beside each stored transition (:meth:`CostStorage.annotate`)."""
        return {} if self.exploration is None else {"novelty": (np.float32, np.nan)}

    def _observe_step(self, replay_buffer: ReplayBuffer, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Under optimistic exploration, how new the executed pair is: its ``d_SA`` to the nearest stored
        one (before it is stored), kept beside it in the buffer (``buffer.novelty``) for the critic's bonus."""
        if self.exploration is None:
            return
        replay_buffer.novelty[replay_buffer.pos] = np.nan
        live = replay_buffer.size_live()
        if live == 0 or self._last_executed is None:
            return
        near = self._last_neighbours  # the buffer has not changed since acting looked them up
        if near is None:
            near = self._state_neighbours()
        executed = th.as_tensor(self._last_executed, dtype=th.float32).unsqueeze(1)
        gaps = exploration.pair_distances(executed, near.actions, near.distances, near.mask)[:, 0]  # (n, K)
        replay_buffer.novelty[replay_buffer.pos] = gaps.min(dim=1).values.cpu().numpy()

    def _state_neighbours(self) -> Neighbours:
        """The stored pairs nearest the current states (``n_neighbours`` of them, fewer while the buffer is small)."""
        k = min(self.neighbours.k, self.replay_buffer.size_live())
        return self.replay_buffer.neighbours(self._stored_observation(), k=k, env=self._vec_normalize_env)

    def _optimism(self) -> float:
        """``β`` now (:func:`~lipsafe.lsdpg.exploration.optimism_at`)."""
        progress = self._current_progress_remaining
        return exploration.optimism_at(self.exploration.optimism, self.exploration.decay, progress)

    def _optimistic_candidates(self, actor_actions: np.ndarray) -> tuple[th.Tensor, th.Tensor]:
        """The candidates of :func:`~lipsafe.lsdpg.exploration.candidate_actions` at the current states and
        their optimistic values (:func:`~lipsafe.lsdpg.exploration.optimistic_values`), ``(n, M, A)`` and ``(n, M)``."""
        optimism = self._optimism()
        obs, _ = self.policy.obs_to_tensor(self._last_obs)
        mu = th.as_tensor(actor_actions, dtype=th.float32, device=self.device)
        with _acting(self.critic), frozen(self.critic):
            actions = mu.clone().requires_grad_(True)
            q1, q2 = self.critic(obs, actions)[:2]
            upper = (q1 + q2) / 2 + optimism * (q1 - q2).abs() / 2
            (direction,) = th.autograd.grad(upper.sum(), actions)
        controller = None
        if self.initial_policy is not None:
            controller = th.as_tensor(self.policy.scale_action(self._initial_policy_action()), dtype=th.float32)
        candidates = exploration.candidate_actions(mu, direction, self.exploration.step, controller)
        n, m, _ = candidates.shape
        with th.no_grad(), _acting(self.critic):
            rows = map_obs(lambda o: o.repeat_interleave(m, dim=0), obs)
            q1, q2 = (q.reshape(n, m) for q in self.critic(rows, candidates.reshape(n * m, -1))[:2])
            distance = th.full((n, m), float("inf"))
            live = self.replay_buffer.size_live()
            if live:
                near = self._last_neighbours = self._state_neighbours()
                distance = exploration.novelty(candidates, near.actions, near.distances, near.mask)
            # An unexplored action may be worth what the reward can change over the effective horizon, even
            # where the critic is still flat (a sparse reward): the larger of L_Q and L_R / (1 − γ).
            lipschitz = max(self._constant("q"), self._constant("reward") / (1.0 - self.gamma))
            values = exploration.optimistic_values(q1, q2, distance, optimism, lipschitz)
        return candidates, values

    def _keep_near_data(self, actions: np.ndarray) -> np.ndarray:
        """Safety monitor: move actions with ``min_j d_SA > safety_radius`` toward the nearest executed one.

        ``d_SA((s, a), (s_j, a_j)) = ‖s − s_j‖ + ‖a − a_j‖`` over the state neighbours ``j`` of ``s``; the
        action moves on the segment to the ``a_j`` of smallest ``d_SA``, just far enough to be inside
        the radius (all the way to ``a_j`` when ``‖s − s_j‖`` alone exceeds it).
        """
        live = self.replay_buffer.size_live()
        if live == 0:
            return actions
        near = self._last_neighbours if self._last_neighbours is not None else self._state_neighbours()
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
        return self.constants.estimates

    def _certified_bound(self, name: str) -> float | None:
        """Certified actor/critic constant (cached: an SVD per layer); ``None`` without a certificate."""
        network = self.actor if name == "actor" else self.critic
        return self.constants.certified(name, network.certified_lipschitz, self._n_updates)

    def _constant(self, name: str) -> float:
        """The ``L`` in use: given by the user, certified (critic with spectral norm), or estimated."""
        spectral_critic = name == "q" and self.policy.critic_spectral_norm
        return self.constants.value(name, (lambda: self._certified_bound("critic")) if spectral_critic else None)

    def _policy_lipschitz(self) -> float:
        """``L_π`` for ``L_V = L_Q (1 + L_π)``: certified for a Lipschitz actor, else the empirical estimate."""
        certified = self._certified_bound("actor") if self.policy.lipschitz_actor is not None else None
        if certified is not None:
            return certified
        return self._actor_empirical if self._actor_empirical is not None else 0.0

    def _constants(self) -> ConstantsSnapshot:
        """This update's constants, each resolved when first read (after the estimates moved)."""
        return ConstantsSnapshot(self._constant, self._policy_lipschitz)

    # ------------------------------------------------------------------ training
    def _n_neighbour_queries(self, batch_size: int) -> int:
        if (
            not self.uses_neighbours
            or self._n_updates % self.neighbours.update_freq != 0
            or self.replay_buffer.size_live() < 2
        ):
            return 0
        return min(batch_size, math.ceil(self.neighbours.virtual_batch_size / self.neighbours.k))

    def _sample(self, batch_size: int, n_queries: int) -> NeighbourReplayBufferSamples:
        """A batch with neighbours for its first ``n_queries`` rows; a buffer without neighbour search
        (allowed when no term needs one, so ``n_queries`` is 0) is sampled as SB3 samples it."""
        if isinstance(self.replay_buffer, NeighbourSearch):
            return self.replay_buffer.sample(batch_size, env=self._vec_normalize_env, n_neighbour_queries=n_queries)
        data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
        return NeighbourReplayBufferSamples(*data[:5])

    def _sample_batch(self, batch_size: int) -> Batch:
        """The real rows, the queried ones with their neighbours, and the virtual rows built from them."""
        n_queries = self._n_neighbour_queries(batch_size)
        samples = self._sample(batch_size, n_queries)
        return Batch(samples, n_queries, self.neighbours.radius, virtual=self.virtual_weight > 0)

    def _fit_initial_policy(self, batch_size: int) -> None:
        """Regress the actor on the initial policy's executed actions, so learning starts from it."""
        losses = []
        for _ in range(self.initial_policy_fit_steps):
            data = self._sample(batch_size, 0)
            loss = F.mse_loss(self.actor(data.observations), data.actions)
            optimizer_step(self.actor.optimizer, loss)
            losses.append(loss.item())
        self.actor_target.load_state_dict(self.actor.state_dict())
        self._initial_policy_fitted = True
        if losses:
            self.logger.record("train/initial_policy_fit_loss", losses[-1])

    def _optimizers(self) -> list[th.optim.Optimizer]:
        """The optimizers whose learning rate follows ``learning_rate``."""
        return [self.actor.optimizer, self.critic.optimizer]

    def _before_updates(self) -> None:
        """Called once per :meth:`train`, before its gradient steps (:class:`~lipsafe.SafeLSDPG` steps λ)."""

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        if not self._initial_policy_fitted:
            self._fit_initial_policy(batch_size)
        self._update_learning_rate(self._optimizers())
        self._before_updates()
        logs: Logs = defaultdict(list)

        with matmul_precision(self.matmul_precision):  # the gradient steps only (docs: matmul_precision)
            for _ in range(gradient_steps):
                self._n_updates += 1
                batch = self._sample_batch(batch_size)

                # 1. Critic: TD3's clipped double-Q on the real rows, Lipschitz intervals on the virtual ones
                #    (virtual rows ride along the real ones through one forward pass of each network).
                current_q = self.critic(batch.critic.observations, batch.critic.actions)
                if batch.queried is not None:
                    _record(logs, self._observe_neighbours(batch, batch.queried_part(current_q[0]).detach()))
                constants = self._constants()
                loss, info = self.critic_loss(batch, current_q, constants)
                _record(logs, info)
                optimizer_step(self.critic.optimizer, loss)
                _record(logs, self._update_cost_critics(batch, constants))

                # 2. Delayed actor: DPG plus the pull toward the best neighbour action.
                if self._n_updates % self.policy_delay == 0:
                    before = self._actor_before_step(batch.samples) if self.max_action_change is not None else None
                    loss, info = self.actor_loss(batch, constants)
                    _record(logs, info)
                    optimizer_step(self.actor.optimizer, loss)
                    if before is not None:
                        change = self._limit_action_change(batch.samples.observations, *before)
                        logs["safety/max_action_change"].append(change)
                    if batch.queried is not None and (
                        self._actor_empirical is None or self._n_updates % _EMPIRICAL_EVERY == 0
                    ):
                        self._actor_empirical = self._empirical_actor_lipschitz(batch.queried)
                    self._update_targets()
        self._record_train_logs(logs)

    def _update_cost_critics(self, batch: Batch, constants: ConstantsSnapshot) -> Info:
        """The cost critics' step after the critics' (none here: :class:`~lipsafe.SafeLSDPG`'s)."""
        return {}

    def critic_loss(
        self, batch: Batch, current_q: tuple[th.Tensor, ...], constants: ConstantsSnapshot
    ) -> tuple[th.Tensor, Info]:
        """``Σ_k MSE(Q_k(s, a), r + γ (1 − d) min_k Q'_k(s', ã'))`` on the real rows (TD3's,
        :func:`~lipsafe.common.losses.clipped_double_q_loss`), plus ``virtual_weight · Σ_k mean_used(err_k)``
        on the virtual rows, ``err`` (:func:`~lipsafe.lsdpg.intervals.virtual_errors`) against
        :func:`~lipsafe.lsdpg.intervals.virtual_interval`. ``ã'`` is TD3's smoothed target action
        (:meth:`_next_actions`, :func:`~lipsafe.common.losses.smoothed_target_actions`)."""
        data, rows = batch.samples, batch.critic
        with th.no_grad():
            next_q = self.critic_target(rows.next_observations, self._next_actions(batch))
        real_next_q = tuple(batch.real_part(q) for q in next_q)
        rewards = data.rewards
        if self.exploration is not None:  # optimism through the targets (§5d)
            novelty = th.as_tensor(self.replay_buffer.novelty.reshape(-1)[batch.slots]).unsqueeze(1).to(rewards)
            rewards = rewards + exploration.novelty_bonus(novelty, self._optimism())
        loss = clipped_double_q_loss(
            tuple(batch.real_part(q) for q in current_q), rewards, data.dones, real_next_q, self.gamma
        )
        info: Info = {"train/critic_loss": loss.detach()}
        virtual = batch.virtual
        if virtual is None:
            return loss, info
        with th.no_grad():
            next_values = batch.virtual_part(th.min(th.cat(next_q, dim=1), dim=1, keepdim=True).values)
            lower, upper = intervals.virtual_interval(
                virtual, next_values, self.gamma, constants.reward, constants.value, constants.delta
            )
        n_used = virtual.use.sum().clamp(min=1.0)
        errors = [
            intervals.virtual_errors(
                batch.virtual_part(q), lower, upper, self.neighbours.virtual_loss, self.neighbours.interval_mode
            )
            for q in current_q
        ]
        virtual_loss = sum((error * virtual.use).sum() / n_used for error in errors)
        info["train/virtual_critic_loss"] = virtual_loss.detach()
        info["train/virtual_fraction"] = virtual.use.mean()
        # How often the interval term acts at all: used rows where the first critic leaves its interval.
        info["train/virtual_active_fraction"] = ((errors[0].detach() > 0).float() * virtual.use).sum() / n_used
        return loss + self.virtual_weight * virtual_loss, info

    @th.no_grad()
    def _next_actions(self, batch: Batch) -> th.Tensor:
        """``ã'`` of the critics' targets on :attr:`Batch.critic`'s rows: TD3's smoothed target action (a fresh
        draw per call; the target actor's forward ``μ'(s')`` is computed once per batch and shared by every
        critic's target — the actor target does not move between the critics' steps)."""
        rows = batch.critic
        if batch.target_actions is None:
            batch.target_actions = self.actor_target(rows.next_observations)
        return smoothed_target_actions(
            batch.target_actions, rows.actions, self.target_policy_noise, self.target_noise_clip
        )

    def policy_objective(self, batch: Batch, policy_actions: th.Tensor, q_values: th.Tensor) -> tuple[th.Tensor, Info]:
        """The deterministic policy gradient's objective, ``−mean Q₁(s, μ(s))`` (:class:`~lipsafe.SafeLSDPG`:
        the Lagrangian one)."""
        return -q_values.mean(), {}

    def actor_loss(self, batch: Batch, constants: ConstantsSnapshot) -> tuple[th.Tensor, Info]:
        """:meth:`policy_objective` ``+ proximal_coef · mean ‖μ(s_i) − a*_i‖²
        + saturation_coef · mean ‖u(s)‖²`` (``u`` the input of the actor's final tanh),
        ``a*_i`` (:func:`~lipsafe.lsdpg.intervals.best_neighbour_actions`) with both sides of the
        comparison from the critic after its step: ``Q₁(s_i, μ(s_i))`` and the neighbours' ``Q₁(s_j, a_j)``."""
        observations = batch.samples.observations
        policy_actions, pre_tanh = self._actor_forward(observations)
        with frozen(self.critic):  # ∂Q/∂a only: the critic's own gradients would be discarded
            q_values = self.critic.q1_forward(observations, policy_actions)
        loss, info = self.policy_objective(batch, policy_actions, q_values)
        queried = batch.queried
        if queried is not None and self.proximal_coef > 0:
            own_actions = batch.queried_part(policy_actions)
            best = intervals.best_neighbour_actions(
                own_actions.detach(),
                batch.queried_part(q_values).detach(),
                queried.neighbours.actions,
                self._neighbour_values(queried),
                queried.neighbours.distances,
                intervals.usable_neighbours(queried.neighbours, self.neighbours.radius),
                constants.q,
                self.neighbours.interval_mode,
            )
            proximal = ((own_actions - best) ** 2).sum(dim=1).mean()
            info["train/proximal_loss"] = proximal.detach()
            # How often a neighbour's action beats μ(s_i), i.e. the pull acts at all.
            moved = (best != own_actions.detach()).any(dim=1)
            info["train/proximal_active_fraction"] = moved.float().mean()
            loss = loss + self.proximal_coef * proximal
        if pre_tanh is not None:
            saturation = (pre_tanh**2).sum(dim=1).mean()
            info["train/saturation_loss"] = saturation.detach()
            loss = loss + self.saturation_coef * saturation
        info["train/actor_loss"] = loss.detach()
        return loss, info

    def _actor_forward(self, observations: Observation) -> tuple[th.Tensor, th.Tensor | None]:
        """``μ(s)``, and the input ``u`` of its final tanh when ``saturation_coef > 0`` (else ``None``)."""
        if self.saturation_coef == 0:
            return self.actor(observations), None
        if not isinstance(self.actor.mu[-1], (th.nn.Tanh, ScaledTanh)):
            raise ValueError(
                f"saturation_coef > 0 penalises the input of the actor's final tanh, but its last module is "
                f"{type(self.actor.mu[-1]).__name__}: use an actor ending in tanh, or saturation_coef=0"
            )
        captured: list[th.Tensor] = []
        handle = self.actor.mu[-1].register_forward_hook(lambda _module, inputs, _out: captured.append(inputs[0]))
        try:
            actions = self.actor(observations)
        finally:
            handle.remove()
        return actions, captured[0]

    @th.no_grad()
    def _neighbour_values(self, queried: QueriedRows) -> th.Tensor:
        """The neighbours' own values ``Q₁(s_j, a_j)``, ``(n, K)``, from the critic as it is now."""
        near = queried.neighbours
        return self.critic.q1_forward(
            intervals.merge_neighbours(near.observations), near.actions.reshape(-1, near.actions.shape[-1])
        ).reshape(near.mask.shape)

    def _observe_neighbours(self, batch: Batch, q_i: th.Tensor) -> Info:
        """Refresh the online Lipschitz estimates (every few neighbour updates: they are moving averages)
        and log the crossed-interval fraction and the mean neighbour distance."""
        queried = batch.queried
        info: Info = {}
        first = any(self.lipschitz_estimates[name] is None for name in ("reward", "delta", "q"))
        if first or self._n_updates % (_ESTIMATE_EVERY * self.neighbours.update_freq) == 0:
            info["safety/crossed_intervals"] = self._update_lipschitz_estimates(
                queried, q_i, self._neighbour_values(queried)
            )
        info["knn/mean_distance"] = queried.neighbours.distances[queried.neighbours.mask].mean()
        if self.replay_buffer.reduced_keys:  # frames, wide vectors: how many answers are proven exact
            info["knn/exact_fraction"] = self.replay_buffer.exact_fraction
        return info

    @th.no_grad()
    def _update_lipschitz_estimates(self, queried: QueriedRows, q_i: th.Tensor, q_j: th.Tensor) -> th.Tensor:
        """Online ``L_R``, ``L_Δs``, ``L_Q`` from the pairs ``(i, j)`` under ``d_SA``; returns the crossed fraction.

        An interval is *crossed* when the critic's values at ``(s_i, a_i)`` and its neighbours
        contradict ``L_Q`` (McShane–Whitney bounds with ``lower > upper``): reported, never hidden.
        """
        ratios = intervals.neighbour_ratios(queried, self.neighbours.radius, q_i, q_j, self._obs_units)
        for name in ("reward", "delta", "q"):
            self.constants.update(name, getattr(ratios, name))
        self._update_cost_estimates(queried, ratios)
        _, _, crossed = neighbour_interval(
            th.cat([q_i, q_j], dim=1),
            th.cat([th.zeros_like(q_i), ratios.d_sa], dim=1),
            self._constant("q"),
            mask=th.cat([th.ones_like(ratios.use[:, :1]), ratios.use], dim=1),
        )
        return crossed.float().mean()

    def _update_cost_estimates(self, queried: QueriedRows, ratios: intervals.NeighbourRatios) -> None:
        """The cost side's online estimates (none here: :class:`~lipsafe.SafeLSDPG`'s)."""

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

    def _actor_before_step(self, data: NeighbourReplayBufferSamples) -> tuple[th.Tensor, th.Tensor]:
        """Parameters and executed-mode actions before the actor step, for :meth:`_limit_action_change`."""
        old_params = parameters_to_vector(self.actor.parameters()).detach().clone()
        with th.no_grad(), _acting(self.actor):
            return old_params, self.actor(data.observations)

    def _target_pairs(self) -> list[tuple[th.nn.Module, th.nn.Module]]:
        """``(network, target)`` pairs the polyak update moves (:class:`~lipsafe.SafeLSDPG` adds its cost critics)."""
        return [(self.critic, self.critic_target), (self.actor, self.actor_target)]

    def _update_targets(self) -> None:
        for network, target in self._target_pairs():
            polyak_update(network.parameters(), target.parameters(), self.tau)
        # Power-iteration vectors are buffers, not parameters: the targets update their own
        # (every few actor updates: with tau = 0.005 their weights move slowly).
        if self._n_updates % (_REFRESH_TARGETS_EVERY * self.policy_delay) == 0:
            self.policy.refresh_target_normalisation()
        # Copy running stats, see SB3 GH issue #996
        polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

    def _record_train_logs(self, logs: Logs) -> None:
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for key, values in logs.items():
            read = _read(values)
            self.logger.record(key, max(read) if key == "safety/max_action_change" else float(np.mean(read)))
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

    @th.no_grad()
    def _empirical_actor_lipschitz(self, queried: QueriedRows) -> float:
        """Largest ``‖μ(s_i) − μ(s_j)‖ / ‖s_i − s_j‖`` over the neighbour pairs (a lower bound of ``L_π``),
        of the actor as it acts (eval mode: no power-iteration step)."""
        near = queried.neighbours
        n, k = near.mask.shape
        with _acting(self.actor):
            actions = self.actor(cat_obs(queried.observations, intervals.merge_neighbours(near.observations)))
        actions_i = actions[:n].unsqueeze(1)
        actions_j = actions[n:].reshape(n, k, -1)
        state_gap = th.linalg.vector_norm(
            intervals.obs_gap(map_obs(lambda o: o.unsqueeze(1), queried.observations), near.observations, 2,
                              self._obs_units),
            dim=-1,
        )  # fmt: skip
        keep = near.mask & (state_gap > 0)
        if not bool(keep.any()):
            return 0.0
        ratios = th.linalg.vector_norm(actions_i - actions_j, dim=-1) / state_gap.clamp(min=1e-12)
        return float(ratios[keep].max())


def _refuse_unknown(cls: type, unknown: dict[str, Any]) -> None:
    """A keyword that became a settings field names it; a cost keyword given to LSDPG names the class that
    takes it; anything else is a typo, with a hint."""
    if not unknown:
        return
    name = next(iter(unknown))
    cost_keyword = (name in RENAMED and RENAMED[name][0] in COST_AWARE_GROUPS) or name in COST_AWARE_FIELDS
    if not cls.cost_aware and (name == "cost_limit" or cost_keyword or _cost_aware_keyword(cls, name)):
        how = f"{RENAMED[name][0]}={{'{RENAMED[name][1]}': ...}}" if name in RENAMED else f"{name}=..."
        raise TypeError(
            f"{cls.__name__} takes no {name}: it has no cost budget. The cost-aware learner is lipsafe.SafeLSDPG, "
            f"which takes LSDPG's keywords and {how}: SafeLSDPG(policy, env, cost_limit=..., {how})"
        )
    if name in RENAMED:
        raise renamed_keyword_error(cls.__name__, name)
    if name in REMOVED:
        raise removed_keyword_error(cls.__name__, name)
    known = {
        parameter
        for klass in cls.__mro__
        if "__init__" in klass.__dict__ and klass.__module__.startswith("lipsafe")
        for parameter in inspect.signature(klass.__dict__["__init__"]).parameters
        if not parameter.startswith("_")
    }
    close = difflib.get_close_matches(name, sorted(known | set(RENAMED)), n=1)
    hint = ""
    if close and close[0] in RENAMED:  # a typo of a keyword of before: the field it became
        hint = f"; did you mean {RENAMED[close[0]][0]}={{'{RENAMED[close[0]][1]}': ...}}?"
    elif close:
        hint = f"; did you mean {close[0]!r}?"
    raise TypeError(f"{cls.__name__}.__init__() got an unexpected keyword argument {name!r}{hint}")


def _cost_aware_keyword(cls: type, name: str) -> bool:
    """Whether a cost-aware subclass of ``cls`` (one that is imported) takes ``name``."""
    todo = list(cls.__subclasses__())
    while todo:
        klass = todo.pop()
        todo.extend(klass.__subclasses__())
        if klass.cost_aware and "__init__" in klass.__dict__ and name in inspect.signature(klass.__init__).parameters:
            return True
    return False
