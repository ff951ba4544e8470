"""Does ``torch.compile`` pay for LSDPG's spectral-norm actor on this machine? (issue 23)

Times one training step of the actor network alone (forward in training mode — one power-iteration
step per layer — and backward) eager and compiled, in one process, interleaved, after warm-up; prints
the compile time too. The plain SB3-style MLP of the same sizes is the reference.

    OMP_NUM_THREADS=1 python benchmarks/investigations/compile_actor.py --obs-dim 17 --action-dim 6 --rounds 5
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
from torch import nn

from lipsafe.nn import LipschitzMLP


def step(network: nn.Module, x: th.Tensor) -> None:
    network(x).pow(2).mean().backward()


def per_step_ms(network: nn.Module, x: th.Tensor, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        step(network, x)
    return (time.perf_counter() - start) / n * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--action-dim", type=int, default=6)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100, help="steps per timed block")
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    x = th.randn(args.batch, args.obs_dim)
    sizes = [args.obs_dim, 256, 256, args.action_dim]
    networks: dict[str, nn.Module] = {
        "plain": nn.Sequential(
            nn.Linear(sizes[0], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, sizes[-1]), nn.Tanh()
        ),
        "spectral": LipschitzMLP(sizes[0], sizes[-1], sizes[1:-1], lipschitz=20.0, squash_output=True),
    }
    start = time.perf_counter()
    networks["spectral_compiled"] = th.compile(LipschitzMLP(sizes[0], sizes[-1], sizes[1:-1], 20.0, squash_output=True))
    step(networks["spectral_compiled"], x)
    compile_s = time.perf_counter() - start
    for network in networks.values():
        for _ in range(10):
            step(network, x)
    times: dict[str, list[float]] = {name: [] for name in networks}
    for _ in range(args.rounds):
        for name, network in networks.items():
            times[name].append(per_step_ms(network, x, args.steps))
    medians = {name: float(np.median(values)) for name, values in times.items()}
    print(
        json.dumps(
            {
                "ms_per_step": medians,
                "compiled/eager": medians["spectral_compiled"] / medians["spectral"],
                "spectral/plain": medians["spectral"] / medians["plain"],
                "compile_s": compile_s,
                "batch": args.batch,
                "sizes": sizes,
                "all": times,
                "torch": th.__version__,
                "commit": git_commit(),
            }
        )
    )


if __name__ == "__main__":
    main()
