"""Environments with a cost signal in ``info["cost"]``, registered with gymnasium on ``import lipsafe``."""

from gymnasium.envs.registration import register, registry

from lipsafe.envs.compass_robot import BiasedCompassRobotEnv, compass_controller
from lipsafe.envs.double_integrator import DoubleIntegratorEnv
from lipsafe.envs.goal_point import GoalPointEnv
from lipsafe.envs.lqg1d import LQG1DEnv
from lipsafe.envs.minigolf import MiniGolfEnv
from lipsafe.envs.pendulum import (
    ConstrainedPendulumEnv,
    PendulumTrackingEnv,
    cautious_tracking_controller,
    upright_controller,
)
from lipsafe.envs.pixel_point import PixelPointEnv, pixel_point_controller
from lipsafe.envs.point_mass import HazardPointMassEnv, cautious_detour_controller, detour_controller
from lipsafe.envs.wrappers import CostPenalty

__all__ = [
    "ENV_IDS",
    "SAFE_CONTROLLERS",
    "BiasedCompassRobotEnv",
    "ConstrainedPendulumEnv",
    "CostPenalty",
    "DoubleIntegratorEnv",
    "GoalPointEnv",
    "HazardPointMassEnv",
    "LQG1DEnv",
    "MiniGolfEnv",
    "PendulumTrackingEnv",
    "PixelPointEnv",
    "cautious_detour_controller",
    "cautious_tracking_controller",
    "compass_controller",
    "detour_controller",
    "pixel_point_controller",
    "upright_controller",
]

# env id -> (entry point, time limit, keyword arguments)
_ENVIRONMENTS = {
    "HazardPointMass-v0": ("lipsafe.envs.point_mass:HazardPointMassEnv", 150, {}),
    "HazardPointMass-v1": (
        "lipsafe.envs.point_mass:HazardPointMassEnv",
        150,
        {"time_penalty": 0.1, "start_noise": 0.1},
    ),
    "ConstrainedPendulum-v0": ("lipsafe.envs.pendulum:ConstrainedPendulumEnv", 200, {}),
    "ConstrainedPendulum-v1": ("lipsafe.envs.pendulum:PendulumTrackingEnv", 200, {}),
    "BiasedCompassRobot-v0": ("lipsafe.envs.compass_robot:BiasedCompassRobotEnv", 200, {}),
    "MiniGolf-v0": ("lipsafe.envs.minigolf:MiniGolfEnv", 20, {}),
    "DoubleIntegrator-v0": ("lipsafe.envs.double_integrator:DoubleIntegratorEnv", 50, {}),
    "LQG1D-v0": ("lipsafe.envs.lqg1d:LQG1DEnv", 20, {}),
    "GoalPoint-v0": ("lipsafe.envs.goal_point:GoalPointEnv", 30, {}),
    "PixelPoint-v0": ("lipsafe.envs.pixel_point:PixelPointEnv", 50, {}),
}
ENV_IDS = tuple(_ENVIRONMENTS)
# The documented safe controller of each task that has one (batch of observations -> batch of actions).
SAFE_CONTROLLERS = {
    "HazardPointMass-v0": detour_controller,
    "HazardPointMass-v1": cautious_detour_controller,
    "ConstrainedPendulum-v0": upright_controller,
    "ConstrainedPendulum-v1": cautious_tracking_controller,
    "BiasedCompassRobot-v0": compass_controller,
    "PixelPoint-v0": pixel_point_controller,
}

for _env_id, (_entry_point, _limit, _kwargs) in _ENVIRONMENTS.items():
    if _env_id not in registry:  # re-importing (e.g. importlib.reload) must not warn about re-registration
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=_limit, kwargs=_kwargs)
