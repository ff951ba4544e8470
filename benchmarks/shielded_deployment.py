"""The learned actor deployed alone and deployed under its shield, after training under the margin certificate.

A suite's variant is trained with the configuration the benchmark uses (the zoo's entry plus the variant's
hyperparameters; the same seed is not the same run as the suite's, whose environments are seeded apart).
Then two deployments of the final model on the same task:

- **unshielded**: ``predict(deterministic=True)``, what SB3's ``evaluate_policy`` and the suite tables measure;
- **shielded**: the actor's action where the margin certificate proves it, else the controller's to the
  episode's end — the same shield as in training, with the networks frozen (``gradient_steps = 0``) and
  ``exploration="actor"``. The shield keeps measuring the controller's runs, as it does in training.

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


def unshielded(model, env_id: str, episodes: int) -> tuple[float, float]:
    """Mean return and mean cost per episode of ``predict(deterministic=True)`` (seeds 20 000, 20 001, …)."""
    from lipsafe.safety import episode_returns_and_costs

    act = lambda o: model.predict(o, deterministic=True)[0]  # noqa: E731
    returns, costs = episode_returns_and_costs(act, gym.make(env_id), episodes, 20_000)
    return float(np.mean(returns)), float(np.mean(costs))


def shielded(model, steps: int) -> dict:
    """The shielded system over ``steps`` more steps, networks frozen: mean episode return and the cost."""
    from lipsafe import SafetyMetricsCallback

    model.exploration, model.gradient_steps = None, 0  # the actor itself, frozen
    model.ep_info_buffer.clear()
    before = dict(model.shield_counts)
    safety = SafetyMetricsCallback(csv_path=False)
    model.learn(steps, reset_num_timesteps=False, callback=safety)
    episodes = list(model.ep_info_buffer)
    counts = {k: model.shield_counts[k] - before.get(k, 0) for k in ("steps", "refused")}
    return {
        "episodes": len(episodes), "return": float(np.mean([e["r"] for e in episodes])),
        "cost": float(safety.summary()["cumulative_cost"]), "refused": counts["refused"] / max(counts["steps"], 1),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="safe-improvement-margin")
    parser.add_argument("--variant", default="lsdpg_margin_decoupled")
    parser.add_argument("--env", default="HazardPointMass-v1")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--deploy-steps", type=int, default=1500)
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
        alone, alone_cost = unshielded(model, args.env, args.eval_episodes)
        row = {"variant": args.variant, "env": args.env, "seed": seed, "steps": suite.envs[args.env],
               "unshielded_return": alone, "unshielded_cost": alone_cost,
               **{f"shielded_{k}": v for k, v in shielded(model, args.deploy_steps).items()}}  # fmt: skip
        print(json.dumps(row), flush=True)
        if args.out:
            with Path(args.out).open("a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
