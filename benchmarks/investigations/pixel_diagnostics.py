"""How much an image actor's output depends on the frame (issue 24's reading of the pixel-point suite).

For 64 PixelPoint-v0 frames at random positions, prints the actor's NatureCNN features (mean, share of
zeros, standard deviation over the frames) and its actions (mean |a|, standard deviation over the
frames): at initialisation for TD3 and LSDPG with the suite's settings (seeds 0–2), and for each
``best_model.zip`` found under ``--runs`` (a suite's log folder). An actor whose action does not vary
over the frames executes one constant action everywhere.

    python benchmarks/investigations/pixel_diagnostics.py [--runs LOG_FOLDER/pixel-point]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/: provenance, throughput

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import TD3

import lipsafe  # noqa: F401 - registers PixelPoint-v0
from lipsafe import LSDPG

POLICY_KWARGS = {"net_arch": [64, 64], "features_extractor_kwargs": {"features_dim": 64}}  # the suite's


def frames(n: int = 64, seed: int = 0) -> th.Tensor:
    env = gym.make("PixelPoint-v0").unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    batch = []
    for _ in range(n):
        env.state = rng.uniform(-1, 1, 2)
        batch.append(env._obs())
    return th.as_tensor(np.stack(batch)).permute(0, 3, 1, 2)  # channels first, as SB3 transposes them


def describe(name: str, model, obs: th.Tensor) -> None:
    actor = model.actor
    with th.no_grad():
        feats = actor.extract_features(obs, actor.features_extractor)
        actions = actor(obs)
    mean_action = ", ".join(f"{v:.2f}" for v in actions.mean(0).tolist())
    print(
        f"{name:48s} features mean {feats.mean():.3f} zeros {(feats == 0).float().mean():.2f} "
        f"std over frames {feats.std(0).mean():.4f} | actions mean |a| {actions.abs().mean():.3f} "
        f"std over frames {actions.std(0).mean():.4f} mean a ({mean_action})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=None, help="a suite's log folder (…/pixel-point)")
    args = parser.parse_args()
    th.set_num_threads(1)
    obs = frames()
    for cls in (TD3, LSDPG):
        for seed in range(3):
            model = cls("CnnPolicy", "PixelPoint-v0", seed=seed, policy_kwargs=POLICY_KWARGS, device="cpu")
            describe(f"{cls.__name__} seed {seed} at initialisation", model, obs)
    if args.runs is not None:
        for path in sorted(args.runs.glob("*/PixelPoint-v0_*/best_model.zip")):
            algo = path.parent.parent.name
            model = (TD3 if algo.startswith("td3") else LSDPG).load(path, device="cpu")
            describe(f"{algo} {path.parent.name} best_model", model, obs)


if __name__ == "__main__":
    main()
