"""One optimiser step over a 256-256 critic pair's tensors: torch's Adam loop, foreach and fused (issue 23).

OMP_NUM_THREADS=1 python benchmarks/investigations/optimizer_step.py --obs-dim 17 --action-dim 6
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks/: provenance, throughput

import argparse
import json
import time

import numpy as np
import torch as th
from provenance import git_commit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--action-dim", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args()
    th.set_num_threads(1)
    width = args.obs_dim + args.action_dim
    shapes = [(256, width), (256,), (256, 256), (256,), (1, 256), (1,)] * 2  # SB3's two critics
    optimizers = {}
    for name, kwargs in {"loop": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}.items():
        params = [th.randn(*shape, requires_grad=True) for shape in shapes]
        for p in params:
            p.grad = th.randn_like(p)
        optimizers[name] = th.optim.Adam(params, lr=1e-3, **kwargs)
        for _ in range(20):
            optimizers[name].step()
    times: dict[str, list[float]] = {name: [] for name in optimizers}
    for _ in range(args.rounds):
        for name, optimizer in optimizers.items():
            start = time.perf_counter()
            for _ in range(args.steps):
                optimizer.step()
            times[name].append((time.perf_counter() - start) / args.steps * 1e3)
    medians = {name: float(np.median(values)) for name, values in times.items()}
    print(json.dumps({"ms_per_step": medians, "tensors": len(shapes), "all": times, "commit": git_commit()}))


if __name__ == "__main__":
    main()
