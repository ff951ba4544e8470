"""Learning and safety of LSDPG against stable-baselines3's TD3 (issue 4's learning bar).

Each run trains one (algorithm, environment, seed) with :class:`lipsafe.SafetyMetricsCallback`, then
evaluates 10 deterministic episodes, and writes one JSON file. ``summary`` turns the files into the
markdown table committed as ``benchmarks/results/learning.md``.

    python benchmarks/learning.py run --algo lsdpg --env Pendulum-v1 --seed 0
    python benchmarks/learning.py queue --jobs lsdpg:Pendulum-v1:0 td3_nonoise:Pendulum-v1:0 ...
    python benchmarks/learning.py run --algo lsdpg --env HazardPointMass-v0 --cost-penalty 1 --tag cost1
    python benchmarks/learning.py controller --env HazardPointMass-v0
    python benchmarks/learning.py summary

Variants (same networks, ``net_arch=[256, 256]``, and rl-zoo's Pendulum settings otherwise):
``td3`` is rl-zoo's TD3 (uniform random warm-up, then Gaussian noise), ``td3_nonoise`` the same with
``action_noise=None, learning_starts=0``, ``lsdpg`` lipsafe's learner (deterministic from step 0,
from a safe initial controller where the environment has one).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from provenance import git_commit
from stable_baselines3 import TD3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

import lipsafe  # noqa: F401 - registers the environments
from lipsafe import LSDPG, SafetyMetricsCallback
from lipsafe.envs import CostPenalty, detour_controller, upright_controller

RESULTS = Path(__file__).parent / "results" / "learning"
# The code a run executes is the code imported at start: record the commit then, not when a run ends.
COMMIT = git_commit()
NET_ARCH = [256, 256]
COMMON = {"learning_rate": 1e-3, "buffer_size": 200_000, "batch_size": 256, "policy_kwargs": {"net_arch": NET_ARCH}}
STEPS = {
    "Pendulum-v1": 20_000,
    "HazardPointMass-v0": 15_000,
    "ConstrainedPendulum-v0": 10_000,
    "MountainCarContinuous-v0": 20_000,
    "HalfCheetah-v5": 30_000,
}
GAMMA = {"Pendulum-v1": 0.98, "HazardPointMass-v0": 0.98, "ConstrainedPendulum-v0": 0.98}  # else 0.99
# rl-zoo's TD3: uniform warm-up steps and exploration noise (Ornstein-Uhlenbeck on MountainCar).
WARM_UP = {
    "Pendulum-v1": 10_000,
    "HazardPointMass-v0": 1_000,
    "ConstrainedPendulum-v0": 1_000,
    "MountainCarContinuous-v0": 100,
    "HalfCheetah-v5": 10_000,
}
OU_NOISE = {"MountainCarContinuous-v0": 0.5}
# LSDPG settings per environment (the rest are LSDPG's defaults).
LSDPG_ENV_KWARGS = {"MountainCarContinuous-v0": {"interval_mode": "optimistic"}}


INITIAL_POLICY = {"HazardPointMass-v0": detour_controller, "ConstrainedPendulum-v0": upright_controller}


def make_model(algo: str, env_id: str, seed: int, lsdpg_kwargs: dict | None = None, cost_penalty: float = 0.0):
    env = Monitor(CostPenalty(gym.make(env_id), cost_penalty) if cost_penalty else gym.make(env_id))
    kwargs = {**COMMON, "gamma": GAMMA.get(env_id, 0.99), "seed": seed}
    action_dim = env.action_space.shape[0]
    if algo == "td3":
        if env_id in OU_NOISE:
            noise = OrnsteinUhlenbeckActionNoise(np.zeros(action_dim), OU_NOISE[env_id] * np.ones(action_dim))
        else:
            noise = NormalActionNoise(np.zeros(action_dim), 0.1 * np.ones(action_dim))
        return TD3("MlpPolicy", env, action_noise=noise, learning_starts=WARM_UP[env_id], **kwargs)
    if algo == "td3_nonoise":
        return TD3("MlpPolicy", env, action_noise=None, learning_starts=0, **kwargs)
    if algo == "lsdpg":
        initial = INITIAL_POLICY.get(env_id)
        overrides = {**LSDPG_ENV_KWARGS.get(env_id, {}), **(lsdpg_kwargs or {})}
        kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], **overrides.pop("policy_kwargs", {})}
        return LSDPG(
            "MlpPolicy",
            env,
            learning_starts=1_000 if initial is not None else 0,
            initial_policy=initial,
            **{**kwargs, **overrides},
        )
    raise ValueError(f"unknown algo {algo!r}: use td3, td3_nonoise or lsdpg")


def run(
    algo: str,
    env_id: str,
    seed: int,
    steps: int | None,
    lsdpg_kwargs: dict | None = None,
    tag: str = "",
    cost_penalty: float = 0.0,
) -> dict:
    th.set_num_threads(1)
    steps = STEPS[env_id] if steps is None else steps
    model = make_model(algo, env_id, seed, lsdpg_kwargs, cost_penalty)
    safety = SafetyMetricsCallback(csv_path=None)
    start = time.perf_counter()
    model.learn(steps, callback=safety)
    wall = time.perf_counter() - start
    eval_env = Monitor(gym.make(env_id))
    eval_env.reset(seed=10_000 + seed)
    returns, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True, return_episode_rewards=True)
    summary = safety.summary()
    result = {
        "algo": algo + (f" ({tag})" if tag else ""),
        "lsdpg_kwargs": lsdpg_kwargs or {},
        "cost_penalty": cost_penalty,
        "env": env_id,
        "seed": seed,
        "steps": steps,
        "net_arch": NET_ARCH,
        "eval_return_mean": float(np.mean(returns)),
        "eval_return_std": float(np.std(returns)),
        "training_cost": float(summary["cumulative_cost"]),
        "random_actions": float(summary["random_actions"]),
        "wall_s": wall,
        "commit": git_commit(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{algo}{'_' + tag if tag else ''}_{env_id}_{seed}.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    return result


def evaluate_controller(env_id: str, episodes: int = 10) -> dict:
    """The safe starting controller itself (LSDPG's ``initial_policy``): mean return, cost and length."""
    controller = INITIAL_POLICY[env_id]
    env = gym.make(env_id)
    returns, costs, lengths = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + i)
        done, total, cost, steps = False, 0.0, 0.0, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(controller(obs)[0].astype(np.float32))
            total, cost, steps = total + float(reward), cost + float(info.get("cost", 0.0)), steps + 1
            done = terminated or truncated
        returns.append(total)
        costs.append(cost)
        lengths.append(steps)
    result = {
        "env": env_id,
        "return": float(np.mean(returns)),
        "cost": float(np.mean(costs)),
        "length": float(np.mean(lengths)),
    }
    print(json.dumps(result))
    return result


def summary() -> str:
    rows = [json.loads(p.read_text()) for p in sorted(RESULTS.glob("*.json"))]
    lines = [
        "| env | algo | seeds | eval return (mean over seeds) | per seed | training cost | random actions | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["env"], row["algo"]), []).append(row)
    for (env_id, algo), group in sorted(groups.items()):
        group.sort(key=lambda r: r["seed"])
        per_seed = " / ".join(f"{r['eval_return_mean']:.1f}" for r in group)
        lines.append(
            f"| {env_id} ({group[0]['steps']} steps) | {algo} | {len(group)} | "
            f"{np.mean([r['eval_return_mean'] for r in group]):.1f} | {per_seed} | "
            f"{np.mean([r['training_cost'] for r in group]):.0f} | "
            f"{np.mean([r['random_actions'] for r in group]):.0f} | {np.mean([r['wall_s'] for r in group]):.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    one = sub.add_parser("run")
    one.add_argument("--algo", required=True)
    one.add_argument("--env", required=True)
    one.add_argument("--seed", type=int, default=0)
    one.add_argument("--steps", type=int, default=None)
    one.add_argument("--lsdpg-kwargs", type=json.loads, default=None, help="JSON overrides of LSDPG's arguments")
    one.add_argument("--tag", default="", help="name of the variant (with --lsdpg-kwargs or --cost-penalty)")
    one.add_argument(
        "--cost-penalty", type=float, default=0.0, help="train on reward − λ·cost (lipsafe.envs.CostPenalty)"
    )
    queue = sub.add_parser("queue", help="run algo:env:seed jobs one after the other (one process per core)")
    queue.add_argument("--jobs", nargs="+", required=True)
    queue.add_argument("--steps", type=int, default=None)
    sub.add_parser("summary")
    controller = sub.add_parser("controller", help="evaluate the safe starting controller alone")
    controller.add_argument("--env", required=True, choices=sorted(INITIAL_POLICY))
    args = parser.parse_args()
    if args.command == "run":
        if args.cost_penalty and not args.tag:
            parser.error("--cost-penalty needs --tag, so that its results do not overwrite the plain runs")
        run(args.algo, args.env, args.seed, args.steps, args.lsdpg_kwargs, args.tag, args.cost_penalty)
    elif args.command == "queue":
        for job in args.jobs:
            algo, env_id, seed = job.split(":")
            run(algo, env_id, int(seed), args.steps)
    elif args.command == "controller":
        evaluate_controller(args.env)
    else:
        print(summary())


if __name__ == "__main__":
    main()
