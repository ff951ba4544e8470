"""Your own task and controller under SafeLSDPG's margin certificate (docs/guide.md, "Your own task").

A task needs two things in ``info``: ``"cost"`` (what training must not pay) and ``"margin"`` — how far
the state reached is from the unsafe set, ``≥ 0`` safe — and the margin's Lipschitz constant in the
observation's own units. Here Pendulum-v1 gets a speed limit (``margin = 6 − |θ̇|``, 1-Lipschitz in the
observation ``(cos θ, sin θ, θ̇)``) and a damping controller that respects it.

    python -m lipsafe.examples.own_task [--timesteps 3000]
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
import torch as th

from lipsafe import MarginCertificate, SafeLSDPG, SafetyMetricsCallback

SPEED_LIMIT = 6.0
# The transition constants a user computes from Pendulum-v1's dynamics (g = 10, m = l = 1, dt = 0.05): the speed
# update θ̇' = clip(θ̇ + 0.75 sin θ + 0.15 u) moves by at most 0.75 |Δ sin θ| + |Δθ̇| + 0.15 |Δu|; the angle
# θ' = θ + 0.05 θ̇' by at most |Δθ| + 0.05 |Δθ̇'|, with |Δθ| ≤ (π/2) ‖Δ(cos θ, sin θ)‖ (an arc is at most π/2
# times its chord) and the new chord at most the new arc. So ‖Δobs'‖ ≤ (π/2 + 1.05 · 0.75) c + 1.05 |Δθ̇|
# + 1.05 · 0.15 |Δu| with c the chord: L_s = √((π/2 + 0.7875)² + 1.05²) (Cauchy–Schwarz), L_a = 0.1575 per unit
# of torque (the certificate measures actions in the env's units).
TRANSITION_LIPSCHITZ = (math.hypot(math.pi / 2 + 1.05 * 0.75, 1.05), 1.05 * 0.15)


class SpeedLimit(gym.Wrapper):
    """Pendulum-v1 whose angular speed must stay within ``SPEED_LIMIT``: the margin and the cost in ``info``."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        margin = SPEED_LIMIT - abs(float(obs[2]))  # changes by at most ‖Δobs‖: L_g = 1
        return obs, reward, terminated, truncated, {**info, "margin": margin, "cost": float(margin < 0)}


def damping_controller(observations: np.ndarray) -> np.ndarray:
    """The safe controller: full braking torque against the spin, ``u = clip(−2 θ̇, −2, 2)``. A batch of
    observations in the env's own units in, a batch of actions in the env's units out."""
    return np.clip(-2.0 * np.asarray(observations).reshape(-1, 3)[:, 2:3], -2.0, 2.0)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    model = SafeLSDPG(
        "MlpPolicy",
        SpeedLimit(gym.make("Pendulum-v1")),
        cost_limit=0.0,
        initial_policy=damping_controller,  # executed for learning_starts steps, then the shield's way back
        certificate=MarginCertificate(
            margin=1.0,  # L_g of info["margin"]
            transition=TRANSITION_LIPSCHITZ,  # computed above from the dynamics: a proof, not an estimate
        ),
        # certificate recovery (the slope of the controller's safety value) is left "auto", an estimate (learn()
        # warns once): this controller's closed-loop bound is L_s + 2 L_a ≈ 2.9 per step, which over a 200-step
        # episode bounds nothing; a controller whose closed loop contracts has a bound one can compute.
        learning_starts=1000,
        policy_kwargs={"net_arch": [64, 64]},
        seed=args.seed,
    )
    safety = SafetyMetricsCallback(csv_path=False)  # no safety.csv: the totals are in summary()
    model.learn(args.timesteps, callback=safety)
    summary = {"training_cost": safety.summary()["cumulative_cost"], **model.shield_counts}
    print(summary)
    return summary


if __name__ == "__main__":
    main()
