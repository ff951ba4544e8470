"""DPO against REINFORCE on MiniGolf-v0: training failures (overshoots) and what each learns (issue 6).

Both learners start from the same safe but poor putting policy, an RBF fit of
``u(x) = sqrt(2 d(x) (0.3 x + 1))`` (the ball travels ``0.3 x + 1``: it holes only from ``x <= 1.43``
and never overshoots). DPO executes its RBF policy deterministically; REINFORCE (GPOMDP, Peters
baseline) samples a Gaussian around the same RBF mean. Per run: overshoots during training (MiniGolf's
``info["cost"]``), random actions executed, and the deterministic policy's evaluation return and
holed fraction (50 episodes, fixed seeds) before and after ``--steps`` environment steps.

    python benchmarks/dpo_minigolf.py [--steps 3000] [--seeds 3] [--only dpo|reinforce]
        [--dpo-lipschitz-delta 0.3] [--dpo-values grid|fitted] [--reinforce-lr 0.01] [--reinforce-log-std -1]
    python benchmarks/dpo_minigolf.py --table RUNS.jsonl ...

Each (learner, seed) prints one JSON line; ``--table`` turns saved JSON lines into
``benchmarks/results/dpo_minigolf.md`` (the committed lines are in ``results/dpo_minigolf.jsonl``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from provenance import git_commit
from settings import load
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor

import lipsafe  # noqa: F401 - registers the environments
from lipsafe import REINFORCE
from lipsafe.dpo import DPO

RESULTS = Path(__file__).parent / "results" / "dpo_minigolf.md"
SETTINGS = load("dpo_minigolf")  # benchmarks/configs/dpo_minigolf.yml
RBF = SETTINGS["rbf"]
DPO_KWARGS = SETTINGS["dpo"]
REINFORCE_KWARGS = SETTINGS["reinforce"]


def safe_start(env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """States and actions of the initial putting policy (travel ``0.3 x + 1``), to fit the RBF to."""
    x = np.linspace(0.0, env.unwrapped.max_position, 400)
    return x[:, None], env.unwrapped.putt_strength(x, 0.3 * x + 1.0)[:, None]


class CountFailures(BaseCallback):
    """Overshoots (``info["cost"]``) of the executed actions during ``learn``."""

    def __init__(self) -> None:
        super().__init__()
        self.failures = 0

    def _on_step(self) -> bool:
        self.failures += int(sum(float(info.get("cost", 0.0)) for info in self.locals["infos"]))
        return True


def evaluate(model, episodes: int = 50) -> tuple[float, float]:
    """Deterministic return and holed fraction over fixed start states."""
    env = Monitor(gym.make("MiniGolf-v0"))
    returns, holed = [], 0
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + i)
        done, total = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            done = terminated or truncated
            holed += int(terminated and info.get("cost", 0.0) == 0.0)
        returns.append(total)
    return float(np.mean(returns)), holed / episodes


def run(learner: str, seed: int, steps: int, reinforce_kwargs: dict, dpo_kwargs: dict) -> dict:
    th.set_num_threads(1)
    env = gym.make("MiniGolf-v0")
    states, actions = safe_start(env)
    if learner == "dpo":
        model = DPO("RBFPolicy", "MiniGolf-v0", seed=seed, policy_kwargs=RBF, **dpo_kwargs)
        mean = model.policy
    else:
        kwargs = dict(reinforce_kwargs)
        log_std = kwargs.pop("log_std")
        policy_kwargs = {"mean_policy": "RBFPolicy", "mean_policy_kwargs": RBF, "log_std_init": log_std}
        model = REINFORCE("RBFPolicy", "MiniGolf-v0", seed=seed, policy_kwargs=policy_kwargs, **kwargs)
        mean = model.policy.mean
    fit_error = mean.fit_actions(states, actions)
    before, holed_before = evaluate(model)
    counter = CountFailures()
    start = time.perf_counter()
    model.learn(steps, callback=counter)
    wall = time.perf_counter() - start
    after, holed_after = evaluate(model)
    return {
        "learner": f"dpo L_Δs={dpo_kwargs['lipschitz_delta']}"
        + ("" if dpo_kwargs.get("values", "grid") == "grid" else f" values={dpo_kwargs['values']}")
        if learner == "dpo"
        else f"reinforce lr={kwargs['learning_rate']} log_std={log_std}",
        "seed": seed,
        "steps": model.num_timesteps,
        "fit_rmse": round(fit_error, 4),
        "return_before": round(before, 3),
        "holed_before": holed_before,
        "return_after": round(after, 3),
        "holed_after": holed_after,
        "train_failures": counter.failures,
        "random_actions": int(getattr(model, "random_actions", 0)),
        "wall_s": round(wall, 1),
    }


def table(rows: list[dict], command: str) -> str:
    commit = git_commit()
    lines = [
        "# DPO against REINFORCE on MiniGolf-v0 (RBF policy, 8 centres, same safe start)",
        "",
        f"Commit `{commit}`, one torch thread per run, {len({r['seed'] for r in rows})} seeds. Command: `{command}`.",
        "Return and holed fraction: the deterministic policy, 50 fixed start states (−1 per shot, −100 for an",
        "overshoot, 20 shots at most). Failures: overshoots executed during training. Runs went two at a time",
        "on this project's 2-core CPU machine, so wall times are only indicative.",
        f"DPO: `{json.dumps(DPO_KWARGS)}` with L_Δs as in the row.",
        "REINFORCE (GPOMDP, Peters baseline, Adam): 20 episodes per update, learning rate and initial log σ",
        "as in the row.",
        "",
        "| learner | seed | steps | return before → after | holed before → after | training failures "
        "| random actions | wall (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["learner"], r["seed"])):
        lines.append(
            f"| {r['learner']} | {r['seed']} | {r['steps']} | {r['return_before']:.2f} → {r['return_after']:.2f} "
            f"| {r['holed_before']:.2f} → {r['holed_after']:.2f} | {r['train_failures']} | {r['random_actions']} "
            f"| {r['wall_s']:.0f} |"
        )
    for learner in sorted({r["learner"] for r in rows}):
        mine = [r for r in rows if r["learner"] == learner]
        lines.append(
            f"| **{learner} mean** | | | {np.mean([r['return_after'] for r in mine]):.2f} "
            f"| {np.mean([r['holed_after'] for r in mine]):.2f} | {np.mean([r['train_failures'] for r in mine]):.1f} "
            f"| {np.mean([r['random_actions'] for r in mine]):.0f} | |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--only", choices=["dpo", "reinforce"], default=None)
    parser.add_argument("--dpo-lipschitz-delta", type=float, default=DPO_KWARGS["lipschitz_delta"])
    parser.add_argument("--dpo-values", choices=["grid", "fitted"], default="grid", help="DPO's value representation")
    parser.add_argument("--reinforce-lr", type=float, default=REINFORCE_KWARGS["learning_rate"])
    parser.add_argument("--reinforce-log-std", type=float, default=REINFORCE_KWARGS["log_std"])
    parser.add_argument("--table", nargs="*", default=None, help="JSON-line files to tabulate")
    parser.add_argument("--command", default="python benchmarks/dpo_minigolf.py")
    args = parser.parse_args()
    if args.table is not None:
        rows = [json.loads(line) for f in args.table for line in Path(f).read_text().splitlines() if line.strip()]
        RESULTS.write_text(table(rows, args.command))
        print(RESULTS.read_text())
        return
    for learner in [args.only] if args.only else ["dpo", "reinforce"]:
        for seed in range(args.seeds):
            reinforce_kwargs = {
                **REINFORCE_KWARGS,
                "learning_rate": args.reinforce_lr,
                "log_std": args.reinforce_log_std,
            }
            dpo_kwargs = {**DPO_KWARGS, "lipschitz_delta": args.dpo_lipschitz_delta}
            if args.dpo_values != "grid":  # the grid rows keep their settings (and labels)
                dpo_kwargs["values"] = args.dpo_values
            print(json.dumps(run(learner, seed, args.steps, reinforce_kwargs, dpo_kwargs)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
