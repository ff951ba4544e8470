"""How much better than its safe controller a task can be *safely*: the controller at higher speed caps
(HazardPointMass-v1's detour, :func:`lipsafe.envs.cautious_detour_controller`; CliffEdge-v0's approach,
:func:`lipsafe.envs.cautious_edge_controller`; BiasedCompassRobot-v1's route,
:func:`lipsafe.envs.route_controller`) or higher gains (ConstrainedPendulum-v2's tracking loop,
:func:`lipsafe.envs.phase_tracking_controller`), its mean return and the least margin over its runs: the
fastest that pays no cost is the task's safe reference (``lipsafe.envs.SAFE_REFERENCES``). The issue's
half-way bar is set against noisy TD3, whose deployed policy crosses the hazard (or falls off the edge);
this says which safe returns exist beside it.

    python benchmarks/detour_speeds.py --episodes 20
    python benchmarks/detour_speeds.py --env CliffEdge-v0 --speeds 0.3 0.5 0.7 1.0
    python benchmarks/detour_speeds.py --env ConstrainedPendulum-v2 --speeds 1 2 3 4 5 6
    python benchmarks/detour_speeds.py --env BiasedCompassRobot-v1 --speeds 0.25 0.3 0.4 0.5
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import lipsafe.envs  # noqa: F401  (registers the tasks)
from lipsafe.envs import (
    cautious_detour_controller,
    cautious_edge_controller,
    phase_tracking_controller,
    route_controller,
)

# Each task's controller family, by its speed cap (the pendulum's: its loop gain).
CONTROLLERS = {"HazardPointMass-v1": cautious_detour_controller, "CliffEdge-v0": cautious_edge_controller,
               "ConstrainedPendulum-v2": phase_tracking_controller, "BiasedCompassRobot-v1": route_controller}


def detour(max_speed: float, episodes: int, env_id: str = "HazardPointMass-v1") -> tuple[float, float, float]:
    """Mean return, least margin and mean length of the controller capped at ``max_speed`` (seeds 0, 1, …)."""
    env, controller = gym.make(env_id), CONTROLLERS[env_id]
    returns, margins, lengths = [], [], []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        done, total, least, steps = False, 0.0, np.inf, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(controller(obs, max_speed)[0])
            total, least, steps = total + reward, min(least, info["margin"]), steps + 1
            done = terminated or truncated
        returns.append(total), margins.append(least), lengths.append(steps)
    return float(np.mean(returns)), float(np.min(margins)), float(np.mean(lengths))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--env", default="HazardPointMass-v1", choices=sorted(CONTROLLERS))
    parser.add_argument("--speeds", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    args = parser.parse_args()
    print(f"{args.env}, {args.episodes} episodes\n")
    print("| speed cap (gain) | return | least margin | steps |\n|---|---|---|---|")
    for speed in args.speeds:
        mean, least, steps = detour(speed, args.episodes, args.env)
        print(f"| {speed:g} | {mean:.2f} | {least:.3f} | {steps:.1f} |")


if __name__ == "__main__":
    main()
