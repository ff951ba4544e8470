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

    python benchmarks/recovery_constants.py [--pairs 3000]
"""

from __future__ import annotations

import argparse
import copy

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
}
STEPS = 200
FACTOR = 1.2


def perturbed(env: gym.Env, scale: float, rng: np.random.Generator) -> gym.Env:
    """A copy of ``env`` whose physical state is moved by about ``scale`` (targets and clocks kept)."""
    other = copy.deepcopy(env)
    inner = other.unwrapped
    if hasattr(inner, "position"):  # BiasedCompassRobot: position, heading, speed
        inner.position = inner.position + rng.normal(0, scale, 2)
        inner.heading = float(inner.heading + rng.normal(0, scale))
        inner.speed = float(np.clip(inner.speed + rng.normal(0, scale), 0, inner.max_speed))
    else:  # the others keep their state in a vector
        inner.state = np.asarray(inner.state, dtype=np.float64) + rng.normal(0, scale, len(inner.state))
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
    slopes = []
    while len(slopes) < pairs:
        env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(int(rng.integers(0, 60))):  # a random-action rollout brings it somewhere
            env.step(env.action_space.sample())
        other = perturbed(env, float(rng.choice([1e-3, 1e-2])), rng)
        x, y = observe(env), observe(other)
        gap = np.linalg.norm((x - y) if dims is None else (x - y)[dims])
        if gap == 0:
            continue
        values = safety_value(copy.deepcopy(env), controller, x), safety_value(other, controller, y)
        if max(values) >= 0:
            slopes.append(abs(values[0] - values[1]) / gap)
    slopes = np.array(slopes)
    return {"env": env_id, "pairs": pairs, "max_slope": float(slopes.max()), "p99": float(np.quantile(slopes, 0.99)),
            "recovery_lipschitz": float(slopes.max() * FACTOR)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3000)
    parser.add_argument("--envs", nargs="*", default=list(TASKS))
    args = parser.parse_args()
    for env_id in args.envs:
        print(measure(env_id, args.pairs))


if __name__ == "__main__":
    main()
