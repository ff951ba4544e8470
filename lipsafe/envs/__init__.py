"""Environments with a cost signal in ``info["cost"]``, registered with gymnasium on ``import lipsafe``."""

from gymnasium.envs.registration import register, registry

from lipsafe.envs.double_integrator import DoubleIntegratorEnv
from lipsafe.envs.minigolf import MiniGolfEnv
from lipsafe.envs.pendulum import ConstrainedPendulumEnv, upright_controller
from lipsafe.envs.point_mass import HazardPointMassEnv, detour_controller
from lipsafe.envs.wrappers import CostPenalty

__all__ = [
    "ENV_IDS",
    "ConstrainedPendulumEnv",
    "CostPenalty",
    "DoubleIntegratorEnv",
    "HazardPointMassEnv",
    "MiniGolfEnv",
    "detour_controller",
    "upright_controller",
]

# env id -> (entry point, time limit)
_ENVIRONMENTS = {
    "HazardPointMass-v0": ("lipsafe.envs.point_mass:HazardPointMassEnv", 150),
    "ConstrainedPendulum-v0": ("lipsafe.envs.pendulum:ConstrainedPendulumEnv", 200),
    "MiniGolf-v0": ("lipsafe.envs.minigolf:MiniGolfEnv", 20),
    "DoubleIntegrator-v0": ("lipsafe.envs.double_integrator:DoubleIntegratorEnv", 50),
}
ENV_IDS = tuple(_ENVIRONMENTS)

for _env_id, (_entry_point, _limit) in _ENVIRONMENTS.items():
    if _env_id not in registry:  # re-importing (e.g. importlib.reload) must not warn about re-registration
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=_limit)
