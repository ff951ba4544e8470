"""Where LSDPG's update time goes: ``train()`` alone (no environment steps) for TD3 and LSDPG variants, split
by the kind of update.

Every model gets the same 10⁴ transitions of uniformly random actions (``throughput.rollout``), 256-256
networks, batch 256. The models take one update each in turn (A B C … A B C …), so that they all see the
same machine noise, and each update is timed by its kind: with ``policy_delay=2`` and the neighbour terms
every ``update_freq=4`` updates, update ``n`` is a critic step alone (``n`` odd), a critic and actor step
(``n ≡ 2 mod 4``) or a critic and actor step with the neighbour work (``n ≡ 0 mod 4``: the look-ups, the
virtual rows in the critic's batch, the neighbours' values and the proximal term; every 16th also the online
estimates and the empirical actor constant). Switching LSDPG's parts off one at a time prices them: the
virtual rows (``virtual_weight=0``), the proximal pull (``proximal_coef=0``), all neighbour work (both 0)
and the spectral-norm actor (``lipschitz_actor=None``). One thread.

    OMP_NUM_THREADS=1 python benchmarks/update_cost.py --env Pendulum-v1 [--updates 800]
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
import torch as th
from provenance import git_commit
from throughput import make, prefill, rollout

NO_NEIGHBOUR_TERMS = {"virtual_weight": 0.0, "proximal_coef": 0.0}
VARIANTS = {
    "td3": ("td3", None),
    "lsdpg (defaults)": ("lsdpg", {}),
    "lsdpg virtual_weight=0": ("lsdpg", {"virtual_weight": 0.0}),
    "lsdpg proximal_coef=0": ("lsdpg", {"proximal_coef": 0.0}),
    "lsdpg without neighbour terms": ("lsdpg", NO_NEIGHBOUR_TERMS),
    "lsdpg lipschitz_actor=None": ("lsdpg", {"policy_kwargs": {"lipschitz_actor": None}}),
    "lsdpg neither": ("lsdpg", {**NO_NEIGHBOUR_TERMS, "policy_kwargs": {"lipschitz_actor": None}}),
}
KINDS = {1: "critic", 3: "critic", 2: "critic+actor", 0: "critic+actor+neighbours"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--updates", type=int, default=800, help="timed updates per model")
    args = parser.parse_args()
    th.set_num_threads(1)
    data = rollout(args.env, 10_000)
    models = {}
    for name, (algo, kwargs) in VARIANTS.items():
        models[name] = make(algo, args.env, 10_000, lsdpg_kwargs=kwargs)
        prefill(models[name], data)
        models[name].learn(150)  # index build, logger, first allocations
    times: dict[str, dict[str, list[float]]] = {name: defaultdict(list) for name in models}
    for _ in range(args.updates):
        for name, model in models.items():
            kind = KINDS[(model._n_updates + 1) % 4]
            start = time.perf_counter()
            model.train(gradient_steps=1, batch_size=256)
            times[name][kind].append(time.perf_counter() - start)
    print(f"{args.env}, commit {git_commit()}; ms per update, median of each kind over {args.updates} interleaved")
    print("updates; mean = (2 critic + critic+actor + critic+actor+neighbours) / 4; 10^4 transitions, one thread\n")
    kinds = ["critic", "critic+actor", "critic+actor+neighbours"]
    print(f"| model | {' | '.join(kinds)} | mean | / TD3's mean |")
    print(f"|---|{'---|' * (len(kinds) + 2)}")
    base = None
    for name, by_kind in times.items():
        medians = {kind: 1000 * float(np.median(by_kind[kind])) for kind in kinds}
        mean = (2 * medians["critic"] + medians["critic+actor"] + medians["critic+actor+neighbours"]) / 4
        base = mean if base is None else base
        cells = " | ".join(f"{medians[kind]:.2f}" for kind in kinds)
        print(f"| {name} | {cells} | {mean:.2f} | {mean / base:.3f} |")


if __name__ == "__main__":
    main()
