"""Training throughput and peak memory of LSDPG against stable-baselines3's TD3 or lipsafe's TD3-Lag.

Both learners get the same networks, batch, ``train_freq`` and a replay buffer pre-filled with the
same transitions (a rollout of uniform random actions: benchmark data, never executed by LSDPG).
Throughput is measured **interleaved in one process** — TD3, LSDPG, TD3, LSDPG, … blocks of
``--block`` environment steps — and reported as medians and their ratio. Peak memory (max RSS) is
measured in one fresh subprocess per learner, since a process's peak never goes down.

    python benchmarks/throughput.py --env Pendulum-v1 --fill 10000 --rounds 5
    python benchmarks/throughput.py --env Pendulum-v1 --lsdpg-kwargs '{}' '{"neighbours": {"update_freq": 4}}'
    python benchmarks/throughput.py memory --env Pendulum-v1 --fill 1000000
    python benchmarks/throughput.py --baseline td3lag --env ConstrainedPendulum-v1 --lsdpg-kwargs '{"cost_limit": 0}'
    python benchmarks/throughput.py --baseline td3lag --env ConstrainedPendulum-v1 --lsdpg-kwargs \
        '{"cost_limit": 0, "certificate": "env", "initial_policy": "controller", "shield": {"coef": 10}}'
    python benchmarks/throughput.py table --env HalfCheetah-v5 --fill 10000 --rounds 24   # the four learners
    python benchmarks/throughput.py table --env Pendulum-v1 --learners all   # and bfloat16 products, optimism
    python benchmarks/throughput.py memory --all --env HalfCheetah-v5 --fill 1000000

With ``--baseline td3lag`` the baseline is lipsafe's TD3-Lag (cost critics, multiplier) and the pre-fill
carries the task's ``info["cost"]``, so a cost-aware LSDPG (``cost_limit`` set) is compared with the
learner it competes with.

Results: ``benchmarks/results/throughput.md``.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import torch as th
from provenance import git_commit
from stable_baselines3 import TD3

import lipsafe  # noqa: F401 - registers the environments
from lipsafe import LSDPG, SafeLSDPG, TD3Lag
from lipsafe.common.cost_buffers import costs_of
from lipsafe.common.precision import matmul_precision
from lipsafe.envs import SAFE_CONTROLLERS

NET_ARCH = [256, 256]


def rollout(env_id: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` transitions of uniform random actions (trajectory-like states for the neighbour index)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    dim = env.observation_space.shape[0]
    data = {
        "observations": np.zeros((n, dim), np.float32),
        "next_observations": np.zeros((n, dim), np.float32),
        "actions": np.zeros((n, env.action_space.shape[0]), np.float32),
        "rewards": np.zeros(n, np.float32),
        "dones": np.zeros(n, np.float32),
        "costs": np.zeros(n, np.float32),
    }
    low, high = env.action_space.low, env.action_space.high
    for t in range(n):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        data["observations"][t], data["next_observations"][t] = obs, next_obs
        data["actions"][t] = 2.0 * (action - low) / (high - low) - 1.0
        data["rewards"][t], data["dones"][t] = reward, float(terminated)
        data["costs"][t] = costs_of([info])[0]
        obs = env.reset()[0] if terminated or truncated else next_obs
    return data


def random_walk(env_id: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` synthetic transitions: a Gaussian random walk in the env's observation dimension (an easy
    case for KD-trees, to separate the neighbour search's cost on real states from the rest)."""
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    obs = np.cumsum(rng.normal(scale=0.05, size=(n, env.observation_space.shape[0])), axis=0)
    return {
        "observations": obs.astype(np.float32),
        "next_observations": (obs + 0.01).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, env.action_space.shape[0])).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "dones": np.zeros(n, np.float32),
        "costs": np.zeros(n, np.float32),
    }


def make(algo: str, env_id: str, fill: int, seed: int = 0, lsdpg_kwargs: dict | None = None):
    kwargs = {
        "learning_starts": 0,
        "batch_size": 256,
        "buffer_size": max(fill + 10_000, 20_000),
        "policy_kwargs": {"net_arch": NET_ARCH},
        "seed": seed,
    }
    overrides = dict(lsdpg_kwargs or {})
    if algo in ("td3", "td3lag"):
        model = (TD3 if algo == "td3" else TD3Lag)("MlpPolicy", env_id, action_noise=None, **kwargs)
        precision = overrides.pop("matmul_precision", None)
        if overrides:
            raise ValueError(f"{algo} takes no {sorted(overrides)} here")
        return model if precision is None else _scoped_train(model, precision)
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], **overrides.pop("policy_kwargs", {})}
    if overrides.get("initial_policy") == "controller":  # the task's documented safe controller
        overrides["initial_policy"] = SAFE_CONTROLLERS[env_id]
    cls = SafeLSDPG if algo == "safe_lsdpg" or "cost_limit" in overrides else LSDPG
    return cls("MlpPolicy", env_id, **kwargs, **overrides)


def prefill(model, data: dict[str, np.ndarray]) -> None:
    """Write the transitions into the buffer arrays (the neighbour index is then built on first use)."""
    buffer = model.replay_buffer
    n = len(data["rewards"])
    for key, value in data.items():
        if not hasattr(buffer, key):  # costs, for a buffer that stores none
            continue
        getattr(buffer, key)[:n] = value.reshape(getattr(buffer, key)[:n].shape)
    buffer.pos, buffer.full = n, False
    if hasattr(buffer, "_reset_index"):
        buffer._reset_index()


def interleaved(models: dict, data: dict[str, np.ndarray], rounds: int, block: int) -> dict[str, list[float]]:
    """Steps/s of each model per round, pre-filled with ``data`` and run A B C A B C ... in ``block`` s."""
    for model in models.values():
        prefill(model, data)
        model.learn(50)  # warm-up: index build, first allocations
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(rounds):
        for name, model in models.items():  # interleaved: all see the same machine noise
            start = time.perf_counter()
            model.learn(block, reset_num_timesteps=False)
            rates[name].append(block / (time.perf_counter() - start))
    return rates


def throughput(
    env_id: str,
    fill: int,
    rounds: int,
    block: int,
    variants: list[dict] | None = None,
    data_kind: str = "rollout",
    baseline: str = "td3",
) -> list[dict]:
    """The baseline (``td3`` or ``td3lag``) and one LSDPG per entry of ``variants`` (``None``: LSDPG's
    defaults), interleaved block by block; one result per LSDPG variant, each against the same baseline
    blocks (reported under the ``td3_*`` keys, with ``baseline`` naming it)."""
    th.set_num_threads(1)
    variants = variants or [{}]
    data = rollout(env_id, fill) if data_kind == "rollout" else random_walk(env_id, fill)
    models = {"td3": make(baseline, env_id, fill)}
    for number, kwargs in enumerate(variants):
        models[f"lsdpg{number}"] = make("lsdpg", env_id, fill, lsdpg_kwargs=kwargs)
    rates = interleaved(models, data, rounds, block)
    td3 = float(np.median(rates["td3"]))
    results = []
    for number, kwargs in enumerate(variants):
        lsdpg = float(np.median(rates[f"lsdpg{number}"]))
        results.append(
            {
                "env": env_id,
                "baseline": baseline,
                "fill": fill,
                "rounds": rounds,
                "block": block,
                "lsdpg_kwargs": kwargs,
                "interleaved_with": variants,
                "data": data_kind,
                "td3_steps_per_s": td3,
                "lsdpg_steps_per_s": lsdpg,
                "ratio": lsdpg / td3,
                # Each block against the TD3 block of its round (same machine state): the median of
                # these pairs is less sensitive to a slow stretch than the ratio of the two medians.
                "round_ratio_median": float(np.median(np.array(rates[f"lsdpg{number}"]) / np.array(rates["td3"]))),
                "td3_all": rates["td3"],
                "lsdpg_all": rates[f"lsdpg{number}"],
            }
        )
    return results


# The zoo's safe_lsdpg entries' certificate and shield, from the task's documented safe controller.
MARGIN_DEFAULT = {
    "certificate": {"margin": "env"},
    "initial_policy": "controller",
    "shield": {"tolerance": 0.05, "target": "executed", "coef": 0.0, "steps": 16},
}
# The four learners of `table`: each LSDPG against the peer a user would otherwise pick.
TABLE = {
    "td3": ("td3", {}),
    "lsdpg": ("lsdpg", {}),
    "td3lag": ("td3lag", {}),
    "lsdpg_cost": ("safe_lsdpg", {"cost_limit": 0, "shield": {"tolerance": 0.05}}),  # the safe-improvement suite's
    # --learners all: the products in bfloat16 (each learner's own gradient steps only; SB3's TD3 and
    # TD3-Lag scoped the same way, so that the peer gets what LSDPG gets) and the optimistic exploration.
    "td3_medium": ("td3", {"matmul_precision": "medium"}),
    "lsdpg_medium": ("lsdpg", {"matmul_precision": "medium"}),
    "td3lag_medium": ("td3lag", {"matmul_precision": "medium"}),
    "lsdpg_cost_medium": ("safe_lsdpg", {"cost_limit": 0, "shield": {"tolerance": 0.05}, "matmul_precision": "medium"}),
    "lsdpg_optimistic": ("lsdpg", {"exploration": "optimistic"}),
    # The zoo's default SafeLSDPG (the margin certificate from the task's safe controller): on the tasks that
    # document their constants and controller only (ConstrainedPendulum-v2, HazardPointMass-v1, CliffEdge-v0).
    "safe_lsdpg_margin": ("safe_lsdpg", {"cost_limit": 0, **MARGIN_DEFAULT}),
}
FIRST_FOUR = ("td3", "lsdpg", "td3lag", "lsdpg_cost")
PAIRS = [  # (learner, the peer it is timed against)
    ("lsdpg", "td3"), ("lsdpg_cost", "td3lag"), ("td3_medium", "td3"), ("lsdpg_medium", "td3"),
    ("lsdpg_medium", "td3_medium"), ("lsdpg_cost_medium", "td3lag"), ("lsdpg_cost_medium", "td3lag_medium"),
    ("lsdpg_optimistic", "td3"), ("safe_lsdpg_margin", "td3lag"),
]  # fmt: skip


def _scoped_train(model, precision: str):
    """SB3's ``train`` under ``matmul_precision`` (the scope LSDPG's own ``matmul_precision`` has)."""
    train = model.train

    def train_scoped(*args, **kwargs):
        with matmul_precision(precision):
            return train(*args, **kwargs)

    model.train = train_scoped
    return model


def table(env_id: str, fill: int, rounds: int, block: int, learners: tuple[str, ...] = FIRST_FOUR) -> dict:
    """SB3's TD3, LSDPG, lipsafe's TD3-Lag and the cost-aware LSDPG on one pre-filled buffer (the same
    transitions, with the task's ``info["cost"]``; 0 where it reports none), interleaved block by block
    in one process; each LSDPG's ratio to its peer (median of each, and median of the per-round ratios)."""
    th.set_num_threads(1)
    data = rollout(env_id, fill)
    chosen = {name: TABLE[name] for name in learners}
    models = {name: make(algo, env_id, fill, lsdpg_kwargs=kwargs) for name, (algo, kwargs) in chosen.items()}
    rates = interleaved(models, data, rounds, block)
    medians = {name: float(np.median(values)) for name, values in rates.items()}
    ratios = {}
    for name, peer in PAIRS:
        if name not in rates or peer not in rates:
            continue
        ratios[f"{name}/{peer}"] = medians[name] / medians[peer]
        ratios[f"{name}/{peer} round median"] = float(np.median(np.array(rates[name]) / np.array(rates[peer])))
    return {
        "command": "table",
        "env": env_id,
        "fill": fill,
        "rounds": rounds,
        "block": block,
        "learners": {name: [algo, kwargs] for name, (algo, kwargs) in chosen.items()},
        "steps_per_s": medians,
        "ratios": ratios,
        "all": rates,
    }


def memory(env_id: str, fill: int, algo: str | None, names: tuple[str, ...] = ("td3", "lsdpg")) -> dict:
    if algo is None:  # parent: one fresh process per learner
        results = {}
        for name in names:
            out = subprocess.run(
                [sys.executable, __file__, "memory", "--env", env_id, "--fill", str(fill), "--algo", name],
                capture_output=True,
                text=True,
                check=True,
            )
            results[name] = json.loads(out.stdout.strip().splitlines()[-1])["peak_rss_mib"]
        if names != ("td3", "lsdpg"):
            ratios = {f"{name}/{peer}": results[name] / results[peer] for name, peer in PAIRS if name in results}
            return {"command": "memory", "env": env_id, "fill": fill, "peak_mib": results, "ratios": ratios}
        return {
            "env": env_id,
            "fill": fill,
            "td3_peak_mib": results["td3"],
            "lsdpg_peak_mib": results["lsdpg"],
            "ratio": results["lsdpg"] / results["td3"],
        }
    th.set_num_threads(1)
    learner, kwargs = TABLE[algo]
    model = make(learner, env_id, fill, lsdpg_kwargs=kwargs)
    prefill(model, rollout(env_id, fill))
    model.learn(200)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {"algo": algo, "peak_rss_mib": peak}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", nargs="?", default="throughput", choices=["throughput", "memory", "table"])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument(
        "--all", action="store_true", help="memory: the four learners of `table` (default: TD3 and LSDPG)"
    )
    parser.add_argument("--fill", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=200, help="environment steps per measured block")
    parser.add_argument(
        "--learners", nargs="+", default=list(FIRST_FOUR), help=f"table: which of {', '.join(TABLE)} ('all': every one)"
    )
    parser.add_argument("--algo", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--data", default="rollout", choices=["rollout", "random-walk"], help="pre-fill data")
    parser.add_argument("--baseline", default="td3", choices=["td3", "td3lag"], help="the learner timed against")
    parser.add_argument(
        "--lsdpg-kwargs",
        type=json.loads,
        nargs="+",
        default=None,
        help="JSON overrides of LSDPG's arguments; several: one LSDPG each, all interleaved with TD3",
    )
    args = parser.parse_args()
    if args.command == "throughput":
        results = throughput(args.env, args.fill, args.rounds, args.block, args.lsdpg_kwargs, args.data, args.baseline)
    elif args.command == "table":
        everyone = tuple(name for name in TABLE if name != "safe_lsdpg_margin")  # it needs a documented task
        learners = everyone if args.learners == ["all"] else tuple(args.learners)
        unknown = sorted(set(learners) - set(TABLE))
        if unknown:
            parser.error(f"--learners: unknown {unknown}; choose from {', '.join(TABLE)} or 'all'")
        results = [table(args.env, args.fill, args.rounds, args.block, learners)]
    else:
        names = FIRST_FOUR if args.all else ("td3", "lsdpg")
        results = [memory(args.env, args.fill, args.algo, names)]
    machine = f"{platform.machine()}, {th.get_num_threads()} torch thread(s), torch {th.__version__}"
    commit = git_commit()
    for result in results:
        print(json.dumps({**result, "machine": machine, "commit": commit}))


if __name__ == "__main__":
    main()
