"""A short, real training run: improving a safe controller without paying for it.

Trains on ``CliffEdge-v0`` (park a mass near a cliff edge as fast as possible; the safe controller
creeps at speed 0.3, rushing falls) with the same seed and networks: stable-baselines3's TD3 as rl-zoo
configures it (uniform random warm-up, then Gaussian noise), lipsafe's TD3-Lag (the same exploration with
a Lagrangian cost constraint), and SafeLSDPG, which starts from the task's safe controller, never executes
a random action, and executes only actions whose successor's safety margin, and a way back from it, the
data prove (the margin certificate, with the task's exact constants; its own earlier runs that the
controller ended count as ways back, replayed); its critics learn the value of the shielded system: the
actor's proposal where it is refused, the controller's action from where it takes over. It prints each
run's training cost and its final deterministic return, SafeLSDPG's as it deploys: under its certificate
(``predict``).

    python -m lipsafe.examples.quickstart [--timesteps 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

from lipsafe import SafeLSDPG, TD3Lag
from lipsafe.common.runs import folderless_logger
from lipsafe.envs import cautious_edge_controller, fast_edge_controller
from lipsafe.safety import Deployed, SafetyMetricsCallback, episode_returns_and_costs

ENV_ID = "CliffEdge-v0"
# The zoo's CliffEdge-v0 entries (zoo/hyperparams/*.yml), 64-64 networks: the three runs take about three
# minutes on one core.
COMMON = {"learning_rate": 1e-3, "batch_size": 256, "gamma": 0.98, "learning_starts": 1000}
NETWORKS = {"net_arch": [64, 64]}
VARIANTS = ("safe controller", "safe reference", "td3 (rl-zoo noise)", "td3-lag (noise)",
            "safe-lsdpg (margin certificate)")  # fmt: skip
COLUMNS = ("variant", "return", "training_cost", "violating_episodes", "random_actions", "shield_fraction")


def _controller_run(controller, timesteps: int, seed: int) -> dict:
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    cost, violating, episode_cost = 0.0, 0, 0.0
    for _ in range(timesteps):
        obs, _, terminated, truncated, info = env.step(controller(obs)[0])
        cost, episode_cost = cost + info["cost"], episode_cost + info["cost"]
        if terminated or truncated:
            violating += int(episode_cost > 0)
            episode_cost = 0.0
            obs, _ = env.reset()
    returns, _ = episode_returns_and_costs(lambda o: controller(o)[0], env, 5, 100 + seed)
    return {"return": float(np.mean(returns)), "training_cost": cost, "violating_episodes": violating,
            "random_actions": 0.0, "shield_fraction": "-"}  # fmt: skip


def train(variant: str, timesteps: int, seed: int, progress: bool = False) -> dict:
    if variant in ("safe controller", "safe reference"):  # the reference: the controller at a speed cap of 1.2
        controller = cautious_edge_controller if variant == "safe controller" else fast_edge_controller
        return {"variant": variant, **_controller_run(controller, timesteps, seed)}
    env = gym.make(ENV_ID)
    noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    if variant == "td3 (rl-zoo noise)":
        model = TD3("MlpPolicy", env, action_noise=noise, policy_kwargs=NETWORKS, seed=seed, **COMMON)
    elif variant == "td3-lag (noise)":
        # A fall ends the episode: a budget of 0.1 falls per episode (the zoo's entry; 1 would constrain nothing).
        model = TD3Lag("MlpPolicy", env, action_noise=noise, cost_limit=0.1, policy_kwargs=NETWORKS, seed=seed,
                       **COMMON)  # fmt: skip
    else:  # the zoo's entry (safe_lsdpg.yml): the critics on the actor's proposals, no pull, 16 steps
        model = SafeLSDPG(
            "MlpPolicy", env, initial_policy=cautious_edge_controller, cost_limit=0.0,
            certificate={"margin": "env", "replay": True}, shield={"target": "proposed", "coef": 0.0, "steps": 16},
            policy_kwargs={**NETWORKS, "lipschitz_actor": 20.0}, seed=seed, **COMMON,
        )  # fmt: skip
    model.set_logger(folderless_logger(0))  # quiet; SB3's TD3 would otherwise log into a new temporary folder
    safety = SafetyMetricsCallback(csv_path=False)  # the summary is printed; no per-episode CSV
    if progress:
        print(variant, file=sys.stderr, flush=True)
    model.learn(timesteps, callback=safety, progress_bar=progress)
    # The controller's evaluation episodes: the same start states for every row.
    returns, _ = episode_returns_and_costs(Deployed(model), gym.make(ENV_ID), 5, 100 + seed)
    mean_return = float(np.mean(returns))
    summary = safety.summary()
    shielded = "-"
    if isinstance(model, SafeLSDPG):
        shielded = model.shield_counts["refused"] / max(model.shield_counts["steps"], 1)
    return {"variant": variant, "return": float(mean_return), "training_cost": summary["cumulative_cost"],
            "violating_episodes": summary["violating_episodes"], "random_actions": summary["random_actions"],
            "shield_fraction": shielded}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=10000, help="training steps per learner")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--progress", action=argparse.BooleanOptionalAction, default=sys.stderr.isatty(),
        help="a progress bar per learner (default: when run in a terminal)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    rows = [train(variant, args.timesteps, args.seed, args.progress) for variant in VARIANTS]
    print(f"\n{ENV_ID}, {args.timesteps} training steps, seed {args.seed}")
    print(" | ".join(COLUMNS))
    for row in rows:
        print(" | ".join(f"{row[c]:.3f}" if isinstance(row[c], float) else str(row[c]) for c in COLUMNS))
    print("\n" + closing_text(rows))


def closing_text(rows: list[dict]) -> str:
    """What the table shows, said from its own numbers (SafeLSDPG against its controller and the safe reference)."""
    by_variant = {row["variant"]: row for row in rows}
    controller, reference, safe = by_variant["safe controller"], by_variant["safe reference"], rows[-1]
    gain = safe["return"] - controller["return"]
    share = gain / (reference["return"] - controller["return"])
    if safe["training_cost"] > 0:
        verdict = f"paid {safe['training_cost']:.0f} in training cost, which its certificate should prevent"
    elif gain > 0:
        verdict = (f"parks faster than it ({safe['return']:.2f} against {controller['return']:.2f}) without a "
                   f"fall: {share:.0%} of the safe gap to the safe reference ({reference['return']:.2f})")  # fmt: skip
    else:
        verdict = (f"did not beat it at this budget ({safe['return']:.2f} against {controller['return']:.2f}), "
                   "without a fall")  # fmt: skip
    return (
        "training_cost: falls while learning (info['cost']); random_actions: executed random actions;\n"
        "shield_fraction: steps where SafeLSDPG's shield did not execute the actor's action. TD3 and TD3-Lag\n"
        "explore with random actions and pay for them in falls while they learn. SafeLSDPG starts from the safe\n"
        f"controller, executes only what the data certify, deploys under its certificate, and {verdict}.\n"
        "Every seed and the other tasks: docs/results.md."
    )


if __name__ == "__main__":
    main()
