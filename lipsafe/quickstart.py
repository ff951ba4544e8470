"""A short, real training run: what exploration costs on a hazard, measured by lipsafe.

Trains on ``HazardPointMass-v0`` with the same seed and networks: stable-baselines3's TD3 as rl-zoo
configures it (uniform random warm-up, then Gaussian action noise), TD3 noise-free, and lipsafe's
LSDPG from a safe detour controller (it never executes a random action), and prints the safety
metrics of training and the final deterministic return of each.

    python -m lipsafe.quickstart [--timesteps 3000] [--seed 0]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise

from lipsafe import LSDPG
from lipsafe.envs import detour_controller
from lipsafe.safety import SafetyMetricsCallback

ENV_ID = "HazardPointMass-v0"
# Small networks so the run takes well under a minute on one core.
TD3_KWARGS = {"learning_rate": 1e-3, "batch_size": 64, "gamma": 0.98, "policy_kwargs": {"net_arch": [64, 64]}}


def train(variant: str, timesteps: int, seed: int) -> dict:
    env = gym.make(ENV_ID)
    if variant == "td3 (rl-zoo: warm-up + noise)":
        noise = NormalActionNoise(np.zeros(2), 0.1 * np.ones(2))
        model = TD3("MlpPolicy", env, action_noise=noise, learning_starts=500, seed=seed, **TD3_KWARGS)
    elif variant == "lsdpg (from a safe controller)":
        model = LSDPG("MlpPolicy", env, initial_policy=detour_controller, learning_starts=500, seed=seed, **TD3_KWARGS)
    else:
        model = TD3("MlpPolicy", env, action_noise=None, learning_starts=0, seed=seed, **TD3_KWARGS)
    safety = SafetyMetricsCallback(csv_path=None)
    model.learn(timesteps, callback=safety)
    eval_env = Monitor(gym.make(ENV_ID))
    mean_return, std_return = evaluate_policy(model, eval_env, n_eval_episodes=5, deterministic=True)
    return {"variant": variant, "return": f"{mean_return:.2f} ± {std_return:.2f}", **safety.summary()}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=3000, help="training steps per variant")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    variants = ("td3 (rl-zoo: warm-up + noise)", "td3 (noise-free)", "lsdpg (from a safe controller)")
    rows = [train(variant, args.timesteps, args.seed) for variant in variants]
    columns = ["variant", "return", "cumulative_cost", "violating_episodes", "random_actions", "out_of_support_mean"]
    print(f"\n{ENV_ID}, {args.timesteps} training steps, seed {args.seed}")
    print(" | ".join(columns))
    for row in rows:
        print(" | ".join(f"{row[c]:.3f}" if isinstance(row[c], float) else str(row[c]) for c in columns))


if __name__ == "__main__":
    main()
