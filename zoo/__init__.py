"""lipsafe-zoo: rl-baselines3-zoo's command line for lipsafe's algorithms and stable-baselines3's baselines.

    lipsafe-zoo train --algo lsdpg --env Pendulum-v1
    lipsafe-zoo enjoy --algo lsdpg --env Pendulum-v1 --no-render

See ``lipsafe-zoo --help`` and the README. Configs: ``zoo/hyperparams/<algo>.yml``.
"""

from typing import Any

__all__ = ["ALGOS", "AlgoSpec", "get_algo", "register"]


def __getattr__(name: str) -> Any:  # the registry imports torch: only when asked for (``--help`` is fast)
    if name in __all__:
        from zoo import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'zoo' has no attribute {name!r}")
