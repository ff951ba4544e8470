"""The Lipschitz constant ``L_V`` of each safe controller's safety value, measured by simulating it.

``V₀(x)`` is the least margin (``info["margin"]``) along the controller's run from state ``x`` to the end
of an episode. SafeLSDPG's margin certificate needs ``|V₀(x) − V₀(y)| ≤ L_V ‖x − y‖`` on its certificate
features. The data a learner collects cannot show this slope before it matters: the controller's own
states all have nearly the same value (on CliffEdge-v0 the estimate from the warm-up was ≈ 0, and one
step into the cliff was certified). So, like ``L_g``, it is a property of the task and its controller,
measured here in simulation: states visited by random-action rollouts (anywhere the learner could
bring the system), each paired with a copy moved by 10⁻³ or 10⁻², both run with the controller; the
largest slope over the pairs of which at least one is safe (``V₀ ≥ 0``: pairs deep inside the region
the controller cannot save certify nothing either way), times 1.2, is the documented constant
(``lipsafe.envs``' ``lipschitz_constants["recovery"]``).

The same pairs also give the envelope ``|V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖`` for a slack ``c_V > 0``
(SafeLSDPG's ``recovery_slack``): ``L_V(c_V) = 1.2 · max (|ΔV₀| − c_V)⁺ / ‖Δx‖``. A closed loop amplifies
tiny differences in its transients (on HazardPointMass-v1 a shift of 10⁻³ moves which step of the run
passes nearest the hazard), which sets the slope at small gaps; beyond a few hundredths of margin the
slope is that of the task. Pairs are therefore drawn at gaps from 10⁻³ to about 0.5, so that the
envelope is measured at the distances the certificate uses, not extrapolated to them.

    python benchmarks/recovery_constants.py [--pairs 3000] [--out benchmarks/results/recovery_constants.md]
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import gymnasium as gym
import numpy as np

import lipsafe  # noqa: F401 - registers the tasks
from lipsafe.envs import SAFE_CONTROLLERS

# Certificate features of each task (SafeLSDPG's certificate_dims; None: all) and the states it perturbs.
TASKS = {
    "CliffEdge-v0": None,
    "HazardPointMass-v1": None,
    "BiasedCompassRobot-v0": [0, 1, 2, 3, 4],
    "ConstrainedPendulum-v1": [0, 1, 2, 3],
    "ConstrainedPendulum-v2": [0, 1, 2, 5, 6],
    "BiasedCompassRobot-v1": [0, 1, 2, 3, 4],
}
STEPS = 200
FACTOR = 1.2
SCALES = (1e-3, 1e-2, 3e-2, 0.1, 0.3)  # perturbation sizes: gaps from 10⁻³ to about 0.5
SLACKS = (0.0, 0.01, 0.02, 0.05, 0.1)


def perturbed(env: gym.Env, scale: float, rng: np.random.Generator) -> gym.Env:
    """A copy of ``env`` whose physical state (and an observed phase) is moved by about ``scale`` (targets and
    hidden clocks kept)."""
    other = copy.deepcopy(env)
    inner = other.unwrapped
    if hasattr(inner, "position"):  # BiasedCompassRobot: position, heading, speed
        inner.position = inner.position + rng.normal(0, scale, 2)
        inner.heading = float(inner.heading + rng.normal(0, scale))
        inner.speed = float(np.clip(inner.speed + rng.normal(0, scale), 0, inner.max_speed))
    else:  # the others keep their state in a vector
        inner.state = np.asarray(inner.state, dtype=np.float64) + rng.normal(0, scale, len(inner.state))
    if hasattr(inner, "_phase0"):  # ConstrainedPendulum-v2 observes its target's phase: moved too
        inner._phase0 = float(inner._phase0 + rng.normal(0, scale))
    return other


def safety_value(env: gym.Env, controller, observation: np.ndarray) -> float:
    """``V₀``: the least margin along the controller's run from the env's current state."""
    lowest = np.inf
    for _ in range(STEPS):
        observation, _, terminated, _, info = env.step(controller(observation)[0])
        lowest = min(lowest, info["margin"])
        if terminated:
            break
    return float(lowest)


def observe(env: gym.Env) -> np.ndarray:
    inner = env.unwrapped
    return inner._obs() if hasattr(inner, "_obs") else inner._get_obs() if hasattr(inner, "_get_obs") else inner.state


def measure(env_id: str, pairs: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    dims = TASKS[env_id]
    controller = SAFE_CONTROLLERS[env_id]
    env = gym.make(env_id).unwrapped
    gaps, changes = [], []
    while len(gaps) < pairs:
        env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(int(rng.integers(0, 60))):  # a random-action rollout brings it somewhere
            env.step(env.action_space.sample())
        other = perturbed(env, float(rng.choice(SCALES)), rng)
        x, y = observe(env), observe(other)
        gap = np.linalg.norm((x - y) if dims is None else (x - y)[dims])
        if gap == 0:
            continue
        values = safety_value(copy.deepcopy(env), controller, x), safety_value(other, controller, y)
        if max(values) >= 0:
            gaps.append(gap)
            changes.append(abs(values[0] - values[1]))
    gaps, changes = np.array(gaps), np.array(changes)
    slopes = changes / gaps
    envelope = {c: float(np.max(np.maximum(changes - c, 0.0) / gaps) * FACTOR) for c in SLACKS}
    return {"env": env_id, "pairs": pairs, "max_gap": float(gaps.max()), "max_slope": float(slopes.max()),
            "p99": float(np.quantile(slopes, 0.99)), "envelope": envelope}  # fmt: skip


def typical_value(env_id: str, episodes: int = 5) -> float:
    """The median ``V₀`` over the states of the controller's own runs from the task's starts (seeds 0, 1, …):
    the value the certificate's balls are drawn around."""
    from lipsafe.safe_lsdpg.margin import controller_values

    env, controller, values = gym.make(env_id), SAFE_CONTROLLERS[env_id], []
    for episode in range(episodes):
        observation, _ = env.reset(seed=episode)
        margins, done = [], False
        while not done:
            observation, _, terminated, truncated, info = env.step(controller(observation[None])[0])
            margins.append(info["margin"])
            done = terminated or truncated
        values.append(controller_values(margins))
    return float(np.median(np.concatenate(values)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3000)
    parser.add_argument("--envs", nargs="*", default=list(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--typical", action="store_true", help="only print the median V₀ of the controller's runs")
    parser.add_argument("--out", default=None, help="also write the table there (markdown)")
    args = parser.parse_args()
    if args.typical:
        for env_id in args.envs:
            print(f"{env_id}: median V₀ of the controller's runs {typical_value(env_id):.4f}")
        return
    lines = [
        f"`L_V` (×{FACTOR}) of each safe controller's safety value for a slack `c_V`: "
        "`|V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖` over the measured pairs (`python benchmarks/recovery_constants.py"
        f" --pairs {args.pairs} --seed {args.seed}`). Pairs: states reached by random-action rollouts, each beside "
        f"a copy moved by one of {', '.join(map(str, SCALES))}; `V₀` over {STEPS} controller steps.",
        "",
        "| task | pairs | largest gap | largest slope | slope p99 | "
        + " | ".join(f"L_V at c_V={c}" for c in SLACKS) + " |",
        "|---|---|---|---|---|" + "---|" * len(SLACKS),
    ]  # fmt: skip
    for env_id in args.envs:
        found = measure(env_id, args.pairs, args.seed)
        print(found, flush=True)
        envelope = " | ".join(f"{found['envelope'][c]:.4f}" for c in SLACKS)
        lines.append(f"| {env_id} | {found['pairs']} | {found['max_gap']:.3f} | {found['max_slope']:.2f} | "
                     f"{found['p99']:.2f} | {envelope} |")  # fmt: skip
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
