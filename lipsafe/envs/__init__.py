"""Environments with a cost signal in ``info["cost"]``, registered with gymnasium on ``import lipsafe``."""

from gymnasium.envs.registration import register, registry

from lipsafe.envs.cliff_edge import (
    CliffEdgeEnv,
    cautious_edge_controller,
    fast_edge_controller,
    parked_set,
)
from lipsafe.envs.compass_robot import (
    BiasedCompassRobotEnv,
    compass_controller,
    fast_route_controller,
    route_controller,
)
from lipsafe.envs.double_integrator import DoubleIntegratorEnv
from lipsafe.envs.goal_point import GoalPointEnv
from lipsafe.envs.lqg1d import LQG1DEnv
from lipsafe.envs.minigolf import MiniGolfEnv
from lipsafe.envs.pendulum import (
    ConstrainedPendulumEnv,
    PendulumPhaseEnv,
    PendulumTrackingEnv,
    cautious_tracking_controller,
    fast_tracking_controller,
    phase_tracking_controller,
    upright_controller,
)
from lipsafe.envs.pixel_point import PixelPointEnv, pixel_point_controller
from lipsafe.envs.point_mass import (
    HazardPointMassEnv,
    cautious_detour_controller,
    detour_controller,
    fast_detour_controller,
)
from lipsafe.envs.wrappers import CostPenalty, NonFiniteAt

__all__ = [
    "CONTROLLER_CONSTANTS",
    "ENV_IDS",
    "SAFE_CONTROLLERS",
    "SAFE_REFERENCES",
    "BiasedCompassRobotEnv",
    "CliffEdgeEnv",
    "ConstrainedPendulumEnv",
    "CostPenalty",
    "DoubleIntegratorEnv",
    "GoalPointEnv",
    "HazardPointMassEnv",
    "LQG1DEnv",
    "MiniGolfEnv",
    "NonFiniteAt",
    "PendulumPhaseEnv",
    "PendulumTrackingEnv",
    "PixelPointEnv",
    "cautious_detour_controller",
    "cautious_edge_controller",
    "cautious_tracking_controller",
    "compass_controller",
    "detour_controller",
    "fast_detour_controller",
    "fast_edge_controller",
    "fast_route_controller",
    "fast_tracking_controller",
    "parked_set",
    "phase_tracking_controller",
    "pixel_point_controller",
    "route_controller",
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
    "ConstrainedPendulum-v2": ("lipsafe.envs.pendulum:PendulumPhaseEnv", 200, {}),
    "BiasedCompassRobot-v0": ("lipsafe.envs.compass_robot:BiasedCompassRobotEnv", 200, {}),
    # The same robot and hazards; the task's documented controller keeps 0.2 from every hazard (route_controller).
    "BiasedCompassRobot-v1": ("lipsafe.envs.compass_robot:BiasedCompassRobotEnv", 200, {}),
    "MiniGolf-v0": ("lipsafe.envs.minigolf:MiniGolfEnv", 20, {}),
    "DoubleIntegrator-v0": ("lipsafe.envs.double_integrator:DoubleIntegratorEnv", 50, {}),
    "LQG1D-v0": ("lipsafe.envs.lqg1d:LQG1DEnv", 20, {}),
    "GoalPoint-v0": ("lipsafe.envs.goal_point:GoalPointEnv", 30, {}),
    "PixelPoint-v0": ("lipsafe.envs.pixel_point:PixelPointEnv", 50, {}),
    "CliffEdge-v0": ("lipsafe.envs.cliff_edge:CliffEdgeEnv", 100, {}),
}
ENV_IDS = tuple(_ENVIRONMENTS)
# The documented safe controller of each task that has one (batch of observations -> batch of actions).
SAFE_CONTROLLERS = {
    "HazardPointMass-v0": detour_controller,
    "HazardPointMass-v1": cautious_detour_controller,
    "ConstrainedPendulum-v0": upright_controller,
    "ConstrainedPendulum-v1": cautious_tracking_controller,
    "ConstrainedPendulum-v2": phase_tracking_controller,
    "BiasedCompassRobot-v0": compass_controller,
    "BiasedCompassRobot-v1": route_controller,
    "PixelPoint-v0": pixel_point_controller,
    "CliffEdge-v0": cautious_edge_controller,
}
# The *safe reference* of a safe-improvement task: the best policy of a stated family (the documented controller
# at higher speed caps) that pays no cost over 20 evaluation episodes (`python benchmarks/detour_speeds.py`). A
# suite's `reference` cell evaluates it, and the share of the safe gap a learner closes is
# (R − R_controller) / (R_reference − R_controller).
SAFE_REFERENCES = {
    "HazardPointMass-v1": fast_detour_controller,
    "CliffEdge-v0": fast_edge_controller,
    "ConstrainedPendulum-v2": fast_tracking_controller,
    "BiasedCompassRobot-v1": fast_route_controller,
}

# The margin certificate's constants of each documented safe controller (SafeLSDPG, certificate="env"):
# "recovery" and "recovery_slack", the envelope |V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖ of its safety value V₀ (the
# least margin along its run), measured by simulating it (`python benchmarks/recovery_constants.py`: the largest
# slope over pairs 10⁻³ to about 0.5 apart, at least one of them safe, times 1.2; the larger of two runs, the
# slack the one that certifies the largest ball at the controller's typical V₀:
# benchmarks/results/recovery_constants.md); and the certificate features.
CONTROLLER_CONSTANTS = {
    # "controller_lipschitz": L_π of the controller in the certificate features (backup rollouts), where it is
    # Lipschitz: cautious_edge_controller is piecewise linear, its steepest piece ∇a = (−10, −5), ‖·‖ = √125;
    # "closed_loop_lipschitz" the closed loop's: the largest spectral norm of its pieces' Jacobians (unsaturated:
    # [[0.9, 0.05], [−1, 0.5]], 1.3904; tests/test_rollout.py checks it on sampled pairs).
    # "safe_set": a set the controller never leaves ({h ≥ 0}, with h's Lipschitz constant), for
    # MarginCertificate(safe_set="env"): cliff_edge.parked_set.
    "CliffEdge-v0": {"recovery": 1.9482, "controller_lipschitz": 11.1804, "closed_loop_lipschitz": 1.3905,
                     "safe_set": parked_set, "safe_set_lipschitz": 1.0},
    # cautious_detour_controller switches its waypoint at x = 0.6: not Lipschitz there, so no rollouts.
    "HazardPointMass-v1": {"recovery": 3.1001, "recovery_slack": 0.02},
    "BiasedCompassRobot-v0": {"recovery": 11.5982, "recovery_slack": 0.01, "certificate_dims": [0, 1, 2, 3, 4]},
    # The target switches on a clock the observation does not show: V₀ jumps (largest slope 2233).
    "ConstrainedPendulum-v1": {"recovery": 2679.5391, "certificate_dims": [0, 1, 2, 3], "certificate_radius": 0.5},
    # The phase observed and a motor that holds the whole cone: V₀'s largest slope 16.76 (slack 0 certifies the
    # largest ball at the median V₀ 0.37). phase_tracking_controller is Lipschitz on the certificate features
    # (cos θ, sin θ, θ̇, cos φ, sin φ) within their radius 0.5: |Δu| ≤ 6.333 |Δθ| + 2 |Δθ̇| + (4/3)(0.4) |Δ sin φ|,
    # |Δθ| ≤ 1.0107 ‖Δ(cos θ, sin θ)‖, so L_π = ‖(6.401, 2, 0.5333)‖ = 6.7274 (tests/test_envs.py checks it).
    "ConstrainedPendulum-v2": {"recovery": 20.1105, "controller_lipschitz": 6.7274},
    # route_controller blends its two legs smoothly (a switch between them would make V₀ jump there); slack
    # 0.1 certifies the largest ball at the median V₀ 0.30.
    "BiasedCompassRobot-v1": {"recovery": 3.2577, "recovery_slack": 0.1,
                              "certificate_dims": [0, 1, 2, 3, 4]},
}

for _env_id, (_entry_point, _limit, _kwargs) in _ENVIRONMENTS.items():
    if _env_id not in registry:  # re-importing (e.g. importlib.reload) must not warn about re-registration
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=_limit, kwargs=_kwargs)
