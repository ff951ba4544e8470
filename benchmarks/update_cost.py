"""Where LSDPG's update time goes: ``train()`` alone (no environment steps) for TD3 and LSDPG variants.

Every model gets the same 10⁴ transitions of uniformly random actions (``throughput.rollout``),
256-256 networks, batch 256; the variants are timed interleaved (A B C D … A B C D …), ``--blocks``
blocks of ``--updates`` updates each, and the medians are printed with their cost relative to TD3's
update. Switching LSDPG's parts off one at a time splits its extra cost: the spectral-norm actor
(``lipschitz_actor=None`` removes it), the neighbour work (look-ups, neighbour values, proximal term,
estimates) and the virtual transitions' rows in the critic's batch. One thread.

    OMP_NUM_THREADS=1 python benchmarks/update_cost.py --env HalfCheetah-v5 [--blocks 10] [--updates 100]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from provenance import git_commit
from throughput import make, prefill, rollout

VARIANTS = {
    "td3": ("td3", None),
    "lsdpg (defaults)": ("lsdpg", {}),
    "lsdpg virtual_weight=0 (neighbour work without virtual rows)": ("lsdpg", {"virtual_weight": 0.0}),
    "lsdpg virtual_batch_size=0 (no neighbour work)": ("lsdpg", {"virtual_batch_size": 0}),
    "lsdpg virtual_batch_size=0, lipschitz_actor=None (neither)": (
        "lsdpg",
        {"virtual_batch_size": 0, "policy_kwargs": {"lipschitz_actor": None}},
    ),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--blocks", type=int, default=10)
    parser.add_argument("--updates", type=int, default=100)
    args = parser.parse_args()
    th.set_num_threads(1)
    data = rollout(args.env, 10_000)
    models = {}
    for name, (algo, kwargs) in VARIANTS.items():
        models[name] = make(algo, args.env, 10_000, lsdpg_kwargs=kwargs)
        prefill(models[name], data)
        models[name].learn(50)  # index build, logger, first allocations
    rates: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.blocks):
        for name, model in models.items():
            start = time.perf_counter()
            model.train(gradient_steps=args.updates, batch_size=256)
            rates[name].append(args.updates / (time.perf_counter() - start))
    commit = git_commit()
    print(f"{args.env}, commit {commit}; medians of {args.blocks} blocks of {args.updates} updates, 10^4 transitions")
    base = float(np.median(rates["td3"]))
    for name, values in rates.items():
        rate = float(np.median(values))
        print(f"{name}: {rate:.1f} updates/s, {rate / base:.2f}x TD3's rate, {base / rate:.2f}x its time per update")


if __name__ == "__main__":
    main()
