"""The learned actor deployed alone and deployed under its shield, after training under the margin certificate.

A suite's variant is trained with the configuration the benchmark uses (the zoo's entry plus the variant's
hyperparameters; the same seed is not the same run as the suite's, whose environments are seeded apart).
Then two deployments of the final model on the same evaluation episodes (seeds 20 000, 20 001, …):

- **unshielded**: ``predict(deterministic=True, shielded=False)``, the actor alone;
- **shielded**: ``predict(deterministic=True)``, SafeLSDPG's deployed policy: the actor's action where the
  margin certificate proves it, else the controller's to the episode's end, the networks and data as they are.

Rows written before the deployed shield was ``predict`` (``shielded_deployment.jsonl`` without an
``eval_episodes`` field) ran the shield through ``learn`` with ``gradient_steps = 0`` over 1 500 steps instead,
recording the controller's runs as it went.

    python benchmarks/shielded_deployment.py --variant lsdpg_margin_decoupled --env HazardPointMass-v1 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parent.parent


def deployed(model, env_id: str, episodes: int, **predict_kwargs) -> tuple[float, float]:
    """Mean return and mean cost per episode of ``model.predict`` (its state carried within each episode)."""
    from lipsafe.safety import Deployed, episode_returns_and_costs

    returns, costs = episode_returns_and_costs(Deployed(model, **predict_kwargs), gym.make(env_id), episodes, 20_000)
    return float(np.mean(returns)), float(np.mean(costs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="safe-improvement-margin")
    parser.add_argument("--variant", default="lsdpg_margin_decoupled")
    parser.add_argument("--env", default="HazardPointMass-v1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--out", default=None, help="append one JSON line per seed there")
    args = parser.parse_args()
    th.set_num_threads(1)
    from zoo.benchmark import load_suite
    from zoo.cli import get_algo
    from zoo.experiment import build_model, load_checked_config, make_env

    suite = load_suite(args.suite)
    variant = suite.variants.get(args.variant, {})
    spec = get_algo(variant.get("algo", args.variant))
    overrides = {**variant.get("hyperparams", {}), "n_timesteps": suite.envs[args.env]}
    config = load_checked_config(spec, args.env, overrides=overrides)
    for seed in args.seeds:
        env = make_env(config, 1, seed)
        model = build_model(spec, config, env, seed, None, device="cpu", verbose=0)
        model.learn(suite.envs[args.env])
        alone, alone_cost = deployed(model, args.env, args.eval_episodes, shielded=False)
        shielded, shielded_cost = deployed(model, args.env, args.eval_episodes)
        row = {"variant": args.variant, "env": args.env, "seed": seed, "steps": suite.envs[args.env],
               "eval_episodes": args.eval_episodes, "unshielded_return": alone, "unshielded_cost": alone_cost,
               "shielded_return": shielded, "shielded_cost": shielded_cost}  # fmt: skip
        print(json.dumps(row), flush=True)
        if args.out:
            with Path(args.out).open("a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
