"""Where an environment step's time goes, inside ``learn()``: TD3 against LSDPG, component by component.

``throughput.py`` gives the ratio; this script splits it. Both learners get the same pre-filled buffer
as in ``throughput.py`` and run ``learn()`` in alternating blocks; wall-clock timers (``perf_counter``
around the methods below, no profiler) accumulate per learner, and the script prints milliseconds per
environment step for each part. Parts nest (``train`` contains the actor and backward passes, the
neighbour query is inside the buffer's ``sample``), so they do not add up to the total. One thread.

    OMP_NUM_THREADS=1 python benchmarks/investigations/step_profile.py --env HalfCheetah-v5 [--rounds 5] [--block 200]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/: provenance, throughput

import argparse
import functools
import time
from collections import defaultdict
from collections.abc import Callable

import torch as th
from provenance import git_commit
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.td3.policies import Actor
from throughput import make, prefill, rollout

from lipsafe.common.buffers import NeighbourReplayBuffer, NeighbourSearch
from lipsafe.common.neighbours import RingNeighbourIndex
from lipsafe.lsdpg.lsdpg import LSDPG

_totals: dict[tuple[str, str], float] = defaultdict(float)
_current = [""]  # the learner whose block is running


def _timed(owner: object, name: str, label: Callable[..., str] | str) -> None:
    """Wrap ``owner.name`` so that its wall time is added to ``(current learner, label)``."""
    function = getattr(owner, name)
    if getattr(function, "_step_profile", False):
        return  # inherited from a class already wrapped (LSDPG subclasses TD3): time it once

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            key = label(*args, **kwargs) if callable(label) else label
            _totals[(_current[0], key)] += time.perf_counter() - start

    wrapper._step_profile = True
    setattr(owner, name, wrapper)


def _actor_label(_actor: Actor, obs: th.Tensor) -> str:
    if th.is_grad_enabled():
        return "actor forward, with graph (actor update)"
    return f"actor forward, no graph, {'batch (target values)' if len(obs) > 1 else '1 row (acting)'}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--fill", type=int, default=10_000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=200)
    args = parser.parse_args()
    th.set_num_threads(1)
    for owner in (TD3, LSDPG):
        _timed(owner, "train", "train()")
        _timed(owner, "collect_rollouts", "collect_rollouts()")
    _timed(Actor, "forward", _actor_label)
    _timed(th.Tensor, "backward", "backward passes")
    for buffer in (ReplayBuffer, NeighbourReplayBuffer):  # the latter does not call the former's sample
        _timed(buffer, "sample", "replay sample (LSDPG: with neighbours)")
    _timed(RingNeighbourIndex, "query", "  neighbour query")
    _timed(ReplayBuffer, "add", "replay add (SB3's)")
    _timed(NeighbourSearch, "_after_add", "neighbour index insert (after SB3's add)")
    from lipsafe.lsdpg import batch, intervals, lsdpg

    for name in ("_sample_batch", "critic_loss", "actor_loss", "_update_targets", "_update_lipschitz_estimates",
                 "_empirical_actor_lipschitz", "_neighbour_values"):  # fmt: skip
        _timed(LSDPG, name, f"LSDPG.{name}")
    _timed(lsdpg, "optimizer_step", "LSDPG optimizer steps")
    _timed(batch, "virtual_transitions", "intervals.virtual_transitions")
    for name in ("virtual_interval", "best_neighbour_actions"):
        _timed(intervals, name, f"intervals.{name}")

    data = rollout(args.env, args.fill)
    models = {"td3": make("td3", args.env, args.fill), "lsdpg": make("lsdpg", args.env, args.fill)}
    for model in models.values():
        prefill(model, data)
        model.learn(50)  # index build, first allocations
    _totals.clear()
    for _ in range(args.rounds):
        for name, model in models.items():
            _current[0] = name
            start = time.perf_counter()
            model.learn(args.block, reset_num_timesteps=False)
            _totals[(name, "total")] += time.perf_counter() - start
    steps = args.rounds * args.block
    commit = git_commit()
    print(f"{args.env}, {args.fill} transitions, commit {commit}; ms per environment step ({steps} steps each)")
    print(f"{'part':55s} {'TD3':>8s} {'LSDPG':>8s} {'extra':>8s}")
    labels = ["total", *sorted({label for _, label in _totals} - {"total"})]
    for label in labels:
        td3, lsdpg = (_totals.get((name, label), 0.0) / steps * 1e3 for name in ("td3", "lsdpg"))
        print(f"{label:55s} {td3:8.3f} {lsdpg:8.3f} {lsdpg - td3:+8.3f}")


if __name__ == "__main__":
    main()
