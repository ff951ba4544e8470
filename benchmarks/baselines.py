"""Learning curves of the thesis baselines: REINFORCE/GPOMDP and PGPE with a linear policy (issue 5).

On ``DoubleIntegrator-v0`` every learner starts from the stabilising but poor gain ``K = [0.2, 0.8]``
and is evaluated (30 deterministic episodes, fixed seeds) every ``--eval-every`` steps; the table
reports the return, the distance of the gain to the LQR gain, and the LQR controller's own return.
With the MuJoCo extra installed, PGPE also runs on ``InvertedPendulum-v5`` (return 1000 = balanced).

    python benchmarks/baselines.py [--steps 20000] [--seeds 3]

Settings: ``benchmarks/configs/baselines.yml``. Results: ``benchmarks/results/baselines.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from provenance import git_commit
from settings import load
from stable_baselines3.common.evaluation import evaluate_policy

import lipsafe  # noqa: F401 - registers the environments
from lipsafe import PGPE, REINFORCE

RESULTS = Path(__file__).parent / "results" / "baselines.md"
SETTINGS = load("baselines")  # benchmarks/configs/baselines.yml
GAIN = SETTINGS["start_gain"]


def make(variant: dict, env_id: str, seed: int):
    """A learner of ``benchmarks/configs/baselines.yml`` starting from the gain ``GAIN``."""
    if variant["algo"] == "REINFORCE":
        policy_kwargs = {"mean_policy_kwargs": GAIN, **variant.get("policy_kwargs", {})}
        return REINFORCE("LinearPolicy", env_id, seed=seed, policy_kwargs=policy_kwargs, **variant["kwargs"])
    return PGPE("LinearPolicy", env_id, seed=seed, policy_kwargs=GAIN, **variant["kwargs"])


def evaluate(model, env_id: str, n: int = 30) -> float:
    env = gym.make(env_id)
    env.reset(seed=12345)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=n)
    return float(mean)


def gain_of(model) -> np.ndarray:
    policy = model.policy.mean if isinstance(model, REINFORCE) else model.policy
    return policy.get_flat()


def lqr_return(env_id: str, n: int = 30) -> float:
    env = gym.make(env_id)
    gain = env.unwrapped.optimal_gain(0.99)
    env.reset(seed=12345)
    returns = []
    for _ in range(n):
        obs, _ = env.reset()
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(-gain @ obs)
            total, done = total + reward, terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--eval-every", type=int, default=5_000)
    args = parser.parse_args()
    th.set_num_threads(1)
    env_id = "DoubleIntegrator-v0"
    lqr_gain = -gym.make(env_id).unwrapped.optimal_gain(0.99).reshape(-1)
    checkpoints = list(range(0, args.steps + 1, args.eval_every))
    commit = git_commit()
    lines = [
        f"# Baselines on {env_id} (linear policy, start gain K = [0.2, 0.8])",
        "",
        f"Commit `{commit}`, one torch thread, {args.seeds} seeds, 30 deterministic evaluation episodes. "
        f"LQR controller's return: **{lqr_return(env_id):.2f}**; LQR gain θ = {np.round(lqr_gain, 3).tolist()}.",
        "Command: `python benchmarks/baselines.py " + f"--steps {args.steps} --seeds {args.seeds}`",
        "",
        "| learner | " + " | ".join(f"return @ {c}" for c in checkpoints) + " | ‖θ − θ_LQR‖ start → end |",
        "|---|" + "---|" * (len(checkpoints) + 1),
    ]
    for name, variant in SETTINGS["variants"].items():
        curves, gaps = [], []
        for seed in range(args.seeds):
            model = make(variant, env_id, seed)
            start_gap = float(np.linalg.norm(gain_of(model) - lqr_gain))
            curve = [evaluate(model, env_id)]
            for _ in checkpoints[1:]:
                model.learn(args.eval_every, reset_num_timesteps=False)
                curve.append(evaluate(model, env_id))
            curves.append(curve)
            gaps.append((start_gap, float(np.linalg.norm(gain_of(model) - lqr_gain))))
            print(name, seed, np.round(curve, 2).tolist(), gaps[-1], flush=True)
        mean = np.mean(curves, axis=0)
        gap = np.mean(gaps, axis=0)
        lines.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in mean) + f" | {gap[0]:.3f} → {gap[1]:.3f} |")
    try:
        import mujoco  # noqa: F401

        lines += [
            "",
            "## PGPE on InvertedPendulum-v5 (linear policy from zero, 1000 = balanced for the whole episode)",
            "",
        ]
        lines += ["| seed | return before | return after " + f"{args.steps} steps |", "|---|---|---|"]
        for seed in range(args.seeds):
            model = PGPE("LinearPolicy", "InvertedPendulum-v5", seed=seed, **SETTINGS["inverted_pendulum"])
            before = evaluate(model, "InvertedPendulum-v5", n=5)
            model.learn(args.steps)
            after = evaluate(model, "InvertedPendulum-v5", n=5)
            lines.append(f"| {seed} | {before:.1f} | {after:.1f} |")
            print("InvertedPendulum", seed, before, after, flush=True)
    except ImportError:
        lines += ["", "(InvertedPendulum-v5 skipped: the MuJoCo extra is not installed.)"]
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
