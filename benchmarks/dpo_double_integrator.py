"""DPO on DoubleIntegrator-v0 from the stabilising but poor gain K = [0.2, 0.8] (issue 6).

Two settings of the Lipschitz transfer, both with the env's known reward (``reward_function``):
``L_Δs = 0`` (point estimates, the displacement taken as state-independent) and the honest per-coordinate
bound ``L_Δs = |A − I|`` (for ``s' = As + Ba`` the displacement changes by ``(A − I) Δs``). Reported:
the deterministic return (30 fixed start states) and the distance of the gain to the LQR gain, before
and after ``--steps`` steps, and the fraction of targets that differed from the executed action.

    python benchmarks/dpo_double_integrator.py [--steps 2000] [--seed 0]

Results: ``benchmarks/results/dpo_double_integrator.md``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from provenance import git_commit
from settings import load
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import lipsafe  # noqa: F401 - registers the environments
from lipsafe.dpo import DPO

RESULTS = Path(__file__).parent / "results" / "dpo_double_integrator.md"
SETTINGS = load("dpo_double_integrator")  # benchmarks/configs/dpo_double_integrator.yml
START = SETTINGS["start_gain"]
COMMON = SETTINGS["dpo"]


def evaluate(model) -> float:
    env = Monitor(gym.make("DoubleIntegrator-v0"))
    env.reset(seed=5)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=30)
    return float(mean)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    env = gym.make("DoubleIntegrator-v0").unwrapped
    lqr = -env.optimal_gain(0.99).reshape(-1)
    settings = {"L_Δs = 0": 0.0, "L_Δs = abs(A − I)": np.abs(env.A - np.eye(2)).tolist()}
    commit = git_commit()
    lines = [
        "# DPO on DoubleIntegrator-v0 (linear policy, start gain K = [0.2, 0.8])",
        "",
        f"Commit `{commit}`, one torch thread, seed {args.seed}, {args.steps} steps, known reward. "
        f"LQR gain θ = {np.round(lqr, 3).tolist()}. DPO settings: `{COMMON}`.",
        f"Command: `python benchmarks/dpo_double_integrator.py --steps {args.steps} --seed {args.seed}`",
        "",
        "| transfer | return before → after | ‖θ − θ_LQR‖ before → after | θ after | changed targets (mean) "
        "| wall (s) |",
        "|---|---|---|---|---|---|",
    ]
    for name, delta in settings.items():
        model = DPO(
            "LinearPolicy",
            "DoubleIntegrator-v0",
            seed=args.seed,
            lipschitz_delta=delta,
            reward_function=env.reward,
            policy_kwargs=START,
            **COMMON,
        )
        before, gap_before = evaluate(model), float(np.linalg.norm(model.policy.get_flat() - lqr))
        changed = []

        start = time.perf_counter()
        while model.num_timesteps < args.steps:
            model.learn(250, reset_num_timesteps=False)  # one iteration: 5 episodes of 50 steps
            changed.append(model.changed_targets)
        wall = time.perf_counter() - start
        after, theta = evaluate(model), model.policy.get_flat()
        row = (
            f"| {name} | {before:.2f} → {after:.2f} | {gap_before:.3f} → {np.linalg.norm(theta - lqr):.3f} "
            f"| {np.round(theta, 3).tolist()} | {np.nanmean(changed):.2f} | {wall:.0f} |"
        )
        print(row, flush=True)
        lines.append(row)
    RESULTS.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
