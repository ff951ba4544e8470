"""lipsafe-zoo: rl-baselines3-zoo's command line for lipsafe's algorithms and stable-baselines3's baselines.

    lipsafe-zoo train --algo lsdpg --env Pendulum-v1
    lipsafe-zoo enjoy --algo lsdpg --env Pendulum-v1 --no-render

See ``lipsafe-zoo --help`` and the README. Configs: ``zoo/hyperparams/<algo>.yml``.
"""

from zoo.registry import ALGOS, AlgoSpec, get_algo, register

__all__ = ["ALGOS", "AlgoSpec", "get_algo", "register"]
