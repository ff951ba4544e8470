"""A user's controller (``initial_policy``) called as lipsafe's learners call it, with its contract checked.

The contract: a batch of observations in (the env's own units, also under ``VecNormalize``), a batch of
actions out, in the env's units, one per observation. Accepted as well: an SB3 model or policy (its
``predict`` is called deterministically) and a callable that returns ``(actions, state)`` as ``predict``
does. Refused with the fix: a wrong shape, a non-finite action. Out of the action space's bounds: clipped
with one warning (``bounds="clip"``, the default) or refused (``"raise"``).
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

ControllerBounds = Literal["clip", "raise"]


class ControllerError(ValueError):
    """The controller broke its contract (the zoo answers it as a user error)."""


def check_controller_bounds(bounds: str) -> ControllerBounds:
    if bounds not in ("clip", "raise"):
        raise ValueError(f"initial_policy.bounds must be 'clip' or 'raise', got {bounds!r}")
    return bounds  # type: ignore[return-value]


def check_controller(controller: Any) -> None:
    """Refuse at construction what cannot be a controller at all."""
    if not (callable(controller) or hasattr(controller, "predict")):
        raise TypeError(
            "initial_policy must be a callable observations -> actions or have a predict() method, "
            f"got {type(controller).__name__}"
        )


def raw_actions(controller: Any, obs: Any) -> Any:
    if hasattr(controller, "predict"):
        return controller.predict(obs, deterministic=True)[0]
    out = controller(obs)
    if isinstance(out, tuple) and len(out) == 2 and not np.isscalar(out[0]):  # (actions, state), as predict
        return out[0]
    return out


class Controller:
    """``controller`` with its output checked: ``Controller(policy, space, n_envs)(obs)`` is a float32 array of
    shape ``(n_envs, *space.shape)``, finite and inside the bounds.

    :param controller: a callable or an object with SB3's ``predict``.
    :param action_space: the env's action space.
    :param n_envs: observations per call.
    :param bounds: ``"clip"`` (warn once, then clip) or ``"raise"`` for actions outside the bounds.
    """

    def __init__(self, controller: Any, action_space: spaces.Box, n_envs: int, bounds: ControllerBounds = "clip"):
        check_controller(controller)
        self.controller = controller
        self.action_space = action_space
        self.n_envs = n_envs
        self.bounds = check_controller_bounds(bounds)
        self._warned = False

    def __call__(self, obs: Any) -> np.ndarray:
        raw = raw_actions(self.controller, obs)
        shape = (self.n_envs, *self.action_space.shape)
        if raw is None:
            raise ControllerError(f"initial_policy returned None; return a batch of actions of shape {shape}")
        try:
            action = np.asarray(raw, dtype=np.float32)
        except (TypeError, ValueError) as error:
            raise ControllerError(
                f"initial_policy returned {type(raw).__name__} that is not an array of actions ({error}); "
                f"return a batch of actions of shape {shape}"
            ) from None
        if action.shape != shape:  # a scalar or a flat (n,) is ambiguous: whose action is which dimension?
            raise ControllerError(
                f"initial_policy returned actions of shape {action.shape} for {self.n_envs} observation(s); "
                f"return one action per observation, shape {shape}"
            )
        if not np.isfinite(action).all():
            raise ControllerError(
                f"initial_policy returned a non-finite action {action.tolist()}: refused, it would be executed; "
                "fix the controller"
            )
        low, high = self.action_space.low, self.action_space.high
        outside = (action < low) | (action > high)
        if outside.any():
            worst = float(np.max(np.abs(action)))
            where = f"|action| up to {worst:.4g} on a space from {low.min():.4g} to {high.max():.4g}"
            if self.bounds == "raise":
                raise ControllerError(
                    f"initial_policy returned an action outside the action space ({where}); return actions in "
                    "the env's units, inside its bounds, or pass initial_policy={'policy': ..., 'bounds': 'clip'}"
                )
            if not self._warned:
                self._warned = True
                warnings.warn(
                    f"initial_policy returned an action outside the action space ({where}): it is clipped to "
                    "the bounds (initial_policy={'policy': ..., 'bounds': 'raise'} refuses it instead); this warning "
                    "is shown once",
                    stacklevel=3,
                )
            action = np.clip(action, low, high)
        return action


def controller_path(controller: Any) -> str | None:
    """``module:qualname`` of a controller importable by that path (a module-level function or class, or an
    instance's class is not enough: only the object itself), else ``None`` (a lambda, a closure, a model)."""
    module, name = getattr(controller, "__module__", None), getattr(controller, "__qualname__", None)
    if not module or not name or "<" in name or module == "__main__":
        return None
    try:
        found = import_controller(f"{module}:{name}")
    except (ImportError, AttributeError):
        return None
    return f"{module}:{name}" if found is controller else None


def import_controller(path: str) -> Any:
    """The object a :func:`controller_path` names."""
    module, _, name = path.partition(":")
    found: Any = importlib.import_module(module)
    for part in name.split("."):
        found = getattr(found, part)
    return found
