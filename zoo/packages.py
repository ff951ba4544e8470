"""The packages ``--gym-packages`` names (rl-zoo's flag: modules that register environments), imported in
this process and in every ``SubprocVecEnv`` worker.

A console script (``lipsafe-zoo``) does not put the working folder on ``sys.path`` as ``python -m zoo`` does,
and a ``SubprocVecEnv`` worker starts a fresh interpreter (forkserver) that has imported nothing: both would
answer ``NameNotFound`` for an environment that a module of the working folder registers. So the folder goes
on the path and the workers make their environments through :class:`EnvMaker`, which imports the packages first.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass
from typing import Any

import gymnasium as gym

from zoo.errors import ZooError

# What --gym-packages imported in this process, in order: the workers import the same.
GYM_PACKAGES: list[str] = []


def _on_path(folder: str) -> None:
    if folder not in sys.path:
        sys.path.insert(0, folder)


def import_gym_packages(names: list[str], folder: str | None = None) -> None:
    """Import each of ``names`` (from ``folder``, the working folder by default, too) and remember it."""
    _on_path(os.getcwd() if folder is None else folder)
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as error:
            raise ZooError(f"--gym-packages {name}: cannot import it ({error}); install it or fix the name") from None
        if name not in GYM_PACKAGES:
            GYM_PACKAGES.append(name)


@dataclass(frozen=True)
class EnvMaker:
    """``gym.make(env_id)`` after importing ``packages`` from ``folder`` (picklable: a worker calls it)."""

    env_id: str
    packages: tuple[str, ...]
    folder: str

    def __call__(self, **env_kwargs: Any) -> gym.Env:
        _on_path(self.folder)
        for name in self.packages:
            importlib.import_module(name)
        try:  # stable-baselines3's make_vec_env asks for rgb_array frames where the environment takes them
            return gym.make(self.env_id, **{"render_mode": "rgb_array", **env_kwargs})
        except TypeError:
            return gym.make(self.env_id, **env_kwargs)


def env_source(env_id: str, vec_env: str) -> str | EnvMaker:
    """What ``make_vec_env`` gets: the id itself, or for subprocess workers with packages an :class:`EnvMaker`."""
    if vec_env == "subproc" and GYM_PACKAGES:
        return EnvMaker(env_id, tuple(GYM_PACKAGES), os.getcwd())
    return env_id


def split_env_id(env_id: str) -> str:
    """gymnasium's ``module:Env-v0``: import ``module`` (as ``--gym-packages`` would) and return ``Env-v0``."""
    module, _, name = env_id.partition(":")
    if not module or not name:
        raise ZooError(f"--env {env_id!r}: write an environment id, or module:Env-v0 for one a module registers")
    import_gym_packages([module])
    return name
