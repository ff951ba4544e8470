"""Why a deterministic learner trails on a MuJoCo task: its critic's error at the actions it takes and at the
actions it never tried, measured against the true return, and its actor's slope and saturation.

For each saved run (a benchmark run folder holding ``<env>.zip``) the script rolls the deterministic policy
out once, picks ``--states`` states along the episode, and from each, through MuJoCo's own state
(``set_state``), executes the policy's action or a perturbed one (``--deltas``: the policy's action plus a
random direction of that length, clipped to the action box) and then the policy for ``--horizon`` steps: the
discounted return of that rollout is ``Q^π(s, a)`` up to ``γ^horizon``. Beside it, the critic's
``Q₁(s, a)`` (the one the actor ascends) and the twin minimum (the target's). Bias is critic minus return,
averaged over states; the Bellman residual is the critic's own one-step error along the episode,
``r + γ (1 − terminated) min_k Q_k(s', μ(s')) − min_k Q_k(s, μ(s))`` averaged over its steps (positive: the
critic lags its actor on the states that actor visits); ``rank`` is how often the critic ranks a perturbed
action above the policy's while the return says the opposite (the actor's gradient then points the wrong
way). The actor's slope is the largest ``‖Δμ‖ / ‖Δs‖`` over steps of 0.01 in a random direction from each state
on the episode; saturation is the share of action components at ±0.99 or beyond.

    python benchmarks/mujoco_diagnosis.py logs/mujoco-peer/lsdpg/Hopper-v5_1 logs/mujoco-peer/td3/Hopper-v5_1 \\
        --out benchmarks/results/mujoco_peer/diagnosis.jsonl
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th


def _discounted(rewards: list[float], gamma: float) -> float:
    return float(np.sum(np.asarray(rewards) * gamma ** np.arange(len(rewards))))


def _rollout_from(env: gym.Env, qpos: np.ndarray, qvel: np.ndarray, first: np.ndarray, act, horizon: int,
                  gamma: float) -> float:  # fmt: skip
    """The discounted return of ``first`` then the policy, from MuJoCo state ``(qpos, qvel)``."""
    env.reset(seed=0)
    env.unwrapped.set_state(qpos, qvel)
    rewards, action = [], first
    for _ in range(horizon):
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        if terminated or truncated:
            break
        action = act(obs)
    return _discounted(rewards, gamma)


def diagnose(run: Path, states: int, deltas: list[float], horizon: int, seed: int) -> dict:
    from zoo.registry import ALGOS, get_algo

    algo, env_id = run.parent.name, run.name.rsplit("_", 1)[0]
    # A suite's variant (lsdpg_saturation) is a folder of its algorithm's runs: the longest name it starts with.
    registered = algo if algo in ALGOS else max((a for a in ALGOS if algo.startswith(a + "_")), key=len)
    model = get_algo(registered).cls.load(run / f"{env_id}.zip", device="cpu")
    model.policy.set_training_mode(False)
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    gamma = float(model.gamma)

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    def critic(obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with th.no_grad():
            o = th.as_tensor(np.repeat(obs[None], len(actions), 0), dtype=th.float32)
            q1, q2 = model.critic(o, th.as_tensor(actions, dtype=th.float32))[:2]
        return q1.squeeze(1).numpy(), th.minimum(q1, q2).squeeze(1).numpy()

    obs, _ = env.reset(seed=seed)
    trajectory = []  # (obs, the policy's action, qpos, qvel) of each state the episode visits
    rewards, ends = [], []  # for the critic's own Bellman residual along the episode
    for _ in range(1000):
        action = act(obs)
        trajectory.append((obs, action, env.unwrapped.data.qpos.copy(), env.unwrapped.data.qvel.copy()))
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
        ends.append(float(terminated))
        if terminated or truncated:
            break
    # r + γ (1 − terminated) min Q(s', μ(s')) − min Q(s, μ(s)) on the policy's own transitions: > 0 where the
    # critic sits below its own target on the states its actor visits (it lags the actor), whatever the
    # actions it never saw.
    visited = np.asarray([step[0] for step in trajectory] + [obs], dtype=np.float32)
    with th.no_grad():
        v = th.as_tensor(visited)
        on_policy = th.minimum(*model.critic(v, model.actor(v))[:2]).squeeze(1).numpy()
    residual = np.asarray(rewards) + gamma * (1 - np.asarray(ends)) * on_policy[1:] - on_policy[:-1]
    picks = np.linspace(0, max(len(trajectory) - 1, 0), states).astype(int)
    low, high = env.action_space.low, env.action_space.high
    bias = {d: {"q1": [], "min": [], "return": []} for d in [0.0, *deltas]}
    wrong_rank = {d: 0 for d in deltas}
    for t in picks:
        obs, own, qpos, qvel = trajectory[t]
        actions = [own]
        for d in deltas:
            direction = rng.normal(size=own.shape)
            actions.append(np.clip(own + d * direction / np.linalg.norm(direction), low, high))
        actions = np.asarray(actions, dtype=np.float32)
        q1, qmin = critic(obs, actions)
        returns = [_rollout_from(env, qpos, qvel, a, act, horizon, gamma) for a in actions]
        for i, d in enumerate([0.0, *deltas]):
            bias[d]["q1"].append(q1[i] - returns[i])
            bias[d]["min"].append(qmin[i] - returns[i])
            bias[d]["return"].append(returns[i])
            if d and q1[i] > q1[0] and returns[i] < returns[0]:
                wrong_rank[d] += 1
    slopes, saturated = [], []
    for obs, own, _, _ in trajectory[:: max(len(trajectory) // 200, 1)]:
        direction = rng.normal(size=obs.shape)
        step = 0.01 * direction / np.linalg.norm(direction)
        slopes.append(np.linalg.norm(act(obs + step) - own) / 0.01)
        saturated.append(np.mean(np.abs(own) >= 0.99 * high))
    return {
        "run": str(run), "algo": algo, "env": env_id, "states": len(picks), "horizon": horizon, "gamma": gamma,
        "episode_length": len(trajectory),
        "bias": {str(d): {k: float(np.mean(v)) for k, v in b.items()} for d, b in bias.items()},
        "wrong_rank": {str(d): n / len(picks) for d, n in wrong_rank.items()},
        "actor_slope_max": float(np.max(slopes)), "actor_slope_median": float(np.median(slopes)),
        "saturated": float(np.mean(saturated)),
        "bellman_residual": float(np.mean(residual)), "mean_reward": float(np.mean(rewards)),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="benchmark run folders (<algo>/<env>_<n>)")
    parser.add_argument("--states", type=int, default=20)
    parser.add_argument("--deltas", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    parser.add_argument("--horizon", type=int, default=500, help="steps of each rollout (γ^500 ≈ 0.007 at 0.99)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="append one JSON line per run")
    args = parser.parse_args()
    th.set_num_threads(1)
    for run in args.runs:
        row = diagnose(run, args.states, args.deltas, args.horizon, args.seed)
        print(json.dumps(row))
        if args.out is not None:
            with args.out.open("a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
