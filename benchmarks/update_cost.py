"""Where LSDPG's update time goes: ``train()`` alone (no environment steps) for TD3 and LSDPG variants.

Every model gets the same 10⁴ uniformly random Pendulum-v1 transitions, 256-256 networks, batch 256;
the variants are timed interleaved (A B C D A B C D ...), ``--blocks`` blocks of ``--updates``
updates each, and the medians are printed with their ratio to TD3's. One thread.

    OMP_NUM_THREADS=1 python benchmarks/update_cost.py [--blocks 4] [--updates 200]
"""

from __future__ import annotations

import argparse
import subprocess
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3

from lipsafe import LSDPG

COMMON = {
    "learning_rate": 1e-3,
    "batch_size": 256,
    "policy_kwargs": {"net_arch": [256, 256]},
    "learning_starts": 0,
    "seed": 0,
    "buffer_size": 20_000,
}
VARIANTS = {
    "td3": (TD3, {}),
    "lsdpg (defaults: virtual_batch_size=64)": (LSDPG, {}),
    "lsdpg virtual_batch_size=32": (LSDPG, {"virtual_batch_size": 32}),
    "lsdpg virtual_batch_size=0 (no neighbour work)": (LSDPG, {"virtual_batch_size": 0}),
}


def filled(cls, extra: dict, n: int = 10_000):
    model = cls("MlpPolicy", "Pendulum-v1", **COMMON, **extra)
    env = gym.make("Pendulum-v1")
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        model.replay_buffer.add(
            obs[None], next_obs[None], action[None], np.array([reward]), np.array([terminated]),
            [{"TimeLimit.truncated": truncated}],
        )
        obs = next_obs if not (terminated or truncated) else env.reset()[0]
    model._setup_learn(1_000)  # the logger train() writes to
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=4)
    parser.add_argument("--updates", type=int, default=200)
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {name: filled(cls, extra) for name, (cls, extra) in VARIANTS.items()}
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.blocks):
        for name, model in models.items():
            start = time.perf_counter()
            model.train(gradient_steps=args.updates, batch_size=256)
            rates[name].append(args.updates / (time.perf_counter() - start))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(f"commit {commit}; medians of {args.blocks} blocks of {args.updates} updates, 10^4 transitions")
    base = float(np.median(rates["td3"]))
    for name, values in rates.items():
        print(f"{name}: {np.median(values):.1f} updates/s, {np.median(values) / base:.2f}x TD3")


if __name__ == "__main__":
    main()
