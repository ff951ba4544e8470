"""The shield's certificates behind one interface, chosen once when SafeLSDPG sets up (docs/design.md §5b–5c):
:class:`CriticShield`, the cost critic's Lipschitz bound, and
:class:`~lipsafe.safe_lsdpg.certificate.MarginShield`, the margin certificate. The learner asks its
certifier what to execute, tells it what happened, and asks which sampled rows the actor is pulled on; it
never asks which certificate it holds."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import numpy as np
import torch as th

from lipsafe.common.buffers import Neighbours
from lipsafe.common.cost_buffers import costs_of
from lipsafe.lsdpg import intervals
from lipsafe.safe_lsdpg.settings import ShieldSettings
from lipsafe.safe_lsdpg.shield import certified_cost_bound, remaining_budget, shield

# The learner a certifier serves (lipsafe.SafeLSDPG; not imported here: it imports this module).
SafeLSDPG = Any


class Certifier(Protocol):
    """What SafeLSDPG's shield asks of a certificate."""

    counts: dict[str, int]
    # The columns it writes beside each stored transition (``name: (dtype, fill)``, the buffer's ``annotate``).
    columns: dict[str, tuple[type, Any]]
    # Whether a refused row teaches only the pull: the policy objective is averaged over the executed rows.
    pull_only_where_refused: bool
    # What a row the controller executed in the warm-up counts as: refused (its action teaches the actor) or not.
    warm_up_refused: bool

    def act(
        self, model: SafeLSDPG, candidate: np.ndarray, fallback: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The executed actions (scaled) for the actor's ``candidate`` and the controller's ``fallback``, and
        which environments' actor action was refused."""

    def observe(self, model: SafeLSDPG, dones: np.ndarray, infos: list[dict[str, Any]], shielded: bool) -> None:
        """A step about to be stored (``shielded``: its action went through :meth:`act`)."""

    def end_unmeasured(self, indices: np.ndarray) -> None:
        """Episodes cut short by a reset: what they were measuring is lost."""

    def pulled_rows(self, model: SafeLSDPG, slots: np.ndarray, policy_actions: th.Tensor) -> np.ndarray | None:
        """``(n,)`` the sampled rows the actor is pulled on now (``None``: the rows the shield refused)."""

    def record(self, logger: Any, steps: int) -> None:
        """The certificate's own log keys."""


class CriticShield:
    """The cost critic's bound: ``U_c(s, a) = min_j [max_k Q_c,k(s_j, a_j) + L_Qc · d_SA]`` over the executed
    neighbours within ``settings.radius`` must fit the episode's remaining budget (or the fallback's own bound
    plus ``settings.tolerance``). Not a proof: a cost critic reads zero before the first cost (its false
    certifications are counted).

    :param settings: the shield's settings.
    :param n_envs: environments.
    """

    columns: ClassVar[dict[str, tuple[type, Any]]] = {}  # nothing beside the costs
    pull_only_where_refused = False
    warm_up_refused = False

    def __init__(self, settings: ShieldSettings, n_envs: int) -> None:
        self.settings = settings
        self.counts = {"steps": 0, "refused": 0, "certified": 0, "false_certifications": 0}
        self._certified = np.zeros(n_envs, dtype=bool)

    @th.no_grad()
    def act(
        self, model: SafeLSDPG, candidate: np.ndarray, fallback: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``candidate`` where certified, else the largest certified step toward it from ``fallback`` (``None``:
        the executed neighbour action of lowest bound), else the fallback."""
        buffer = model.replay_buffer
        live = buffer.size_live()
        if live == 0:
            return candidate, np.zeros(len(candidate), dtype=bool)
        k = min(model.neighbours.k, live)
        near = buffer.neighbours(model._stored_observation(), k=k, env=model._vec_normalize_env)
        n, k = near.mask.shape
        neighbour_actions = near.actions.reshape(n, k, -1)
        bound_of = self._bounds(model, near, neighbour_actions)
        proposed = th.as_tensor(candidate, dtype=th.float32)
        if fallback is None:  # the executed neighbour action with the lowest certified bound
            bounds = bound_of(neighbour_actions)
            fallback_t = neighbour_actions[th.arange(n), bounds.argmin(dim=1)]
        else:
            fallback_t = th.as_tensor(fallback, dtype=th.float32)
        budget = th.as_tensor(remaining_budget(model.cost_limit, model.episode_costs.running), dtype=th.float32)
        decision = shield(proposed, fallback_t, bound_of, budget, self.settings.tolerance)
        refused, self._certified = decision.refused.cpu().numpy(), decision.certified.cpu().numpy()
        self.counts["steps"] += n
        self.counts["refused"] += int(refused.sum())
        self.counts["certified"] += int(self._certified.sum())
        return decision.actions.cpu().numpy().astype(candidate.dtype), refused

    def _bounds(
        self, model: SafeLSDPG, near: Neighbours, neighbour_actions: th.Tensor
    ) -> Callable[[th.Tensor], th.Tensor]:
        """``(n, M, action_dim)`` candidates → ``(n, M)`` certified cost-to-go ``U_c`` (``+∞`` before ``L_Qc`` has
        an estimate)."""
        n, k = near.mask.shape
        flat = intervals.merge_neighbours(near.observations)
        costs = model._cost_values(flat, neighbour_actions.reshape(n * k, -1)).reshape(n, k)
        lipschitz = model._cost_lipschitz()

        def bound_of(candidates: th.Tensor) -> th.Tensor:
            if lipschitz is None:  # no estimate yet: nothing can be certified
                return th.full(candidates.shape[:2], float("inf"))
            return certified_cost_bound(
                candidates, neighbour_actions, near.distances, costs, near.mask, lipschitz, self.settings.radius
            )

        return bound_of

    def observe(self, model: SafeLSDPG, dones: np.ndarray, infos: list[dict[str, Any]], shielded: bool) -> None:
        unsafe = costs_of(infos) > 0
        self.counts["false_certifications"] += int((self._certified & unsafe).sum())
        self._certified = np.zeros(len(dones), dtype=bool)
        if not getattr(self, "_warned_margin", False) and any("margin" in info for info in infos):
            self._warned_margin = True
            warnings.warn(
                "the environment reports info['margin'] but certificate is None, so SafeLSDPG shields with "
                "its cost critic, which can pay cost while it learns; pass certificate={'margin': L_g} (the "
                "margin's Lipschitz constant), or certificate='env' for a lipsafe task, for the margin certificate",
                stacklevel=4,
            )

    def end_unmeasured(self, indices: np.ndarray) -> None:
        """Nothing is measured across steps by the cost critic's bound."""

    def pulled_rows(self, model: SafeLSDPG, slots: np.ndarray, policy_actions: th.Tensor) -> np.ndarray | None:
        return None

    def record(self, logger: Any, steps: int) -> None:
        """No keys beyond the shield's own."""
