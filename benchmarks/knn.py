"""Benchmark of the neighbour index behind NeighbourReplayBuffer (issue 3).

For each N (ring capacity, pre-filled), d and data kind, runs the training-rate loop — 1 FIFO insert
(overwriting the oldest row) + 1 batch query (256 stored rows, k = 16, the row itself excluded) per
iteration — and reports per-iteration latency (query + insert + amortised rebuilds), insert cost,
the index's memory overhead against the observation array, and recall@k against exact brute force
on a few batches. A brute-force baseline (torch matmul + topk, one batch) is timed beside it.

    OMP_NUM_THREADS=1 python benchmarks/knn.py [--sizes 10000 100000 1000000] [--dims 3 17 39]
        [--iterations 300] [--out benchmarks/results/knn.md]
        [--cache --big-rebuild 16384 --warmup 16384]

``--cache`` turns on the index's per-row cache of big-tree answers (exact; see lipsafe/common/neighbours.py).
Its hit rate depends on how often a row is sampled again within one big build, so its steady state
needs ``--warmup`` untimed iterations (one big-rebuild period) and then a whole period of timed ones.

Everything runs on one core (OMP_NUM_THREADS=1, torch.set_num_threads(1)).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch as th
from provenance import git_commit

from lipsafe.common.neighbours import RingNeighbourIndex

BATCH, K = 256, 16
# A configuration whose first batch takes longer than this is reported and not iterated further.
SLOW_BATCH_S = 3.0


def walk_data(n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    """Trajectory-like rows: 1000-step episodes of a smooth 2nd-order random walk (AR(1) velocity,
    a = 0.95, dt = 0.05), each restarting near a common start, per-dimension scales log-uniform in [0.1, 3]."""
    episode = 1000
    noise = rng.normal(size=(n, dim)).astype(np.float32)
    velocity = np.empty_like(noise)
    velocity[0] = noise[0]
    for t in range(1, n):  # vectorised over dimensions; n steps of a cheap recurrence
        velocity[t] = 0.0 if t % episode == 0 else 0.95 * velocity[t - 1] + noise[t]
    positions = np.empty_like(noise)
    for start in range(0, n, episode):
        seg = velocity[start : start + episode]
        positions[start : start + episode] = 0.05 * np.cumsum(seg, axis=0) + 0.05 * rng.normal(size=dim)
    scales = np.exp(rng.uniform(np.log(0.1), np.log(3.0), size=dim)).astype(np.float32)
    return np.ascontiguousarray(positions * scales)


def make_data(kind: str, n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "uniform":
        return rng.random((n, dim), dtype=np.float32)
    return walk_data(n, dim, rng)


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def brute_force(keys: np.ndarray, live: np.ndarray, queries: np.ndarray, exclude: np.ndarray, k: int) -> np.ndarray:
    """Exact k nearest distances in float64, in chunks of the stored rows."""
    q = th.from_numpy(queries.astype(np.float64))
    best = th.full((len(queries), k), float("inf"), dtype=th.float64)
    live_idx = np.flatnonzero(live)
    for start in range(0, len(live_idx), 200_000):
        idx = live_idx[start : start + 200_000]
        x = th.from_numpy(keys[idx].astype(np.float64))
        d2 = (q * q).sum(1, keepdim=True) - 2 * q @ x.T + (x * x).sum(1)[None]
        d2[th.from_numpy(idx[None, :] == exclude[:, None])] = float("inf")
        both = th.cat([best, d2.clamp_min(0).sqrt()], dim=1)
        best = both.topk(k, dim=1, largest=False).values
    return best.numpy()


def time_brute_force_batch(keys: np.ndarray, queries: np.ndarray, k: int) -> float:
    """One float32 torch brute-force batch (addmm + topk), the baseline."""
    x = th.from_numpy(keys)
    q = th.from_numpy(queries)
    norms = (x * x).sum(1)
    start = time.perf_counter()
    d2 = th.addmm(norms[None], q, x.T, alpha=-2)
    d2.topk(k + 1, dim=1, largest=False)
    return time.perf_counter() - start


def run_config(
    n: int, dim: int, kind: str, iterations: int, seed: int, cache: bool, big_rebuild: int, warmup: int
) -> dict:
    """One configuration, meant to run in a fresh process so its memory growth is its own."""
    th.set_num_threads(1)
    rng = np.random.default_rng([seed, n, dim, kind == "uniform"])
    data = make_data(kind, n + warmup + iterations, dim, rng)
    keys = np.ascontiguousarray(data[:n])
    rss0 = rss_bytes()
    start = time.perf_counter()
    index = RingNeighbourIndex(keys, big_rebuild=big_rebuild, cache=cache)
    index.insert(np.arange(n))  # one rebuild over the full ring
    build_s = time.perf_counter() - start
    growth = max(0, rss_bytes() - rss0)  # RSS growth: trees, masks, bookkeeping
    row = {"N": n, "d": dim, "data": kind, "build_s": build_s}

    next_slot = 0
    for it in range(warmup):  # untimed: fills the cache (and rebuilds) as training would have
        keys[next_slot] = data[n + it]
        index.insert(np.array([next_slot]))
        slots = rng.integers(0, n, size=BATCH)
        index.query(keys[slots], K, exclude=slots)
        next_slot = (next_slot + 1) % n
    index.cache_hits = index.cache_queries = 0

    iter_ms, insert_ms = [], []
    recall_hits = recall_total = 0
    for it in range(iterations):
        t0 = time.perf_counter()
        keys[next_slot] = data[n + warmup + it]
        index.insert(np.array([next_slot]))
        t1 = time.perf_counter()
        slots = rng.integers(0, n, size=BATCH)
        distances, _ = index.query(keys[slots], K, exclude=slots)
        t2 = time.perf_counter()
        next_slot = (next_slot + 1) % n
        iter_ms.append((t2 - t0) * 1e3)
        insert_ms.append((t1 - t0) * 1e3)
        if it < 3:  # recall against float64 brute force on a few batches
            exact = brute_force(keys, index.live, keys[slots], slots, K)
            kth = exact[:, -1:] * (1 + 1e-5) + 1e-6
            recall_hits += int((distances <= kth).sum())
            recall_total += distances.size
        if it == 0 and (t2 - t1) > SLOW_BATCH_S:
            break
    if index._cache_rows is not None:  # allocated at the first query, after the RSS reading
        growth += index._cache_rows.nbytes + index._cache_epoch.nbytes
    row.update(
        mem_overhead=growth / keys.nbytes,
        cache_hit=index.cache_hits / index.cache_queries if index.cache_queries else float("nan"),
        iterations=len(iter_ms),
        iter_ms_median=float(np.median(iter_ms)),
        iter_ms_mean=float(np.mean(iter_ms)),
        iter_ms_p99=float(np.percentile(iter_ms, 99)),
        insert_ms_mean=float(np.mean(insert_ms)),
        insert_ms_max=float(np.max(insert_ms)),
        recall=recall_hits / recall_total if recall_total else float("nan"),
        brute_force_ms=time_brute_force_batch(keys, keys[:BATCH], K) * 1e3,
    )
    return row


def describe_machine() -> str:
    try:
        commit = git_commit()
    except OSError:
        commit = "unknown"
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"commit {commit}, {cpu}, {os.cpu_count()} cores, 1 thread, Python {platform.python_version()}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--dims", type=int, nargs="+", default=[3, 17, 39])
    parser.add_argument("--kinds", nargs="+", default=["trajectory", "uniform"])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cache", action="store_true", help="cache big-tree answers per stored row")
    parser.add_argument("--big-rebuild", type=int, default=16_384, help="inserts between big-tree rebuilds")
    parser.add_argument("--warmup", type=int, default=0, help="untimed iterations before the timed ones")
    parser.add_argument("--out", default=None, help="markdown file to write the table to")
    args = parser.parse_args()
    header = (
        "| N | d | data | index | iterations | iter ms median | mean | p99 | insert ms mean | max (rebuild) | "
        "recall@16 | cache hits | index memory / obs array | big build s | brute force ms/batch |"
    )
    lines = [header, "|" + "---|" * 15]
    index_name = f"{'forest+cache' if args.cache else 'forest'}, big rebuild {args.big_rebuild}"
    print(header, flush=True)
    for n in args.sizes:
        for dim in args.dims:
            for kind in args.kinds:
                # A fresh process per configuration: the RSS growth measured is that configuration's index.
                with multiprocessing.get_context("fork").Pool(1) as pool:
                    r = pool.apply(
                        run_config,
                        (n, dim, kind, args.iterations, args.seed, args.cache, args.big_rebuild, args.warmup),
                    )
                line = (
                    f"| {n:.0e} | {dim} | {kind} | {index_name} | {r['iterations']} | {r['iter_ms_median']:.2f} | "
                    f"{r['iter_ms_mean']:.2f} | {r['iter_ms_p99']:.2f} | {r['insert_ms_mean']:.3f} | "
                    f"{r['insert_ms_max']:.1f} | {r['recall']:.3f} | {r['cache_hit']:.0%} | {r['mem_overhead']:.0%} | "
                    f"{r['build_s']:.2f} | "
                    f"{r['brute_force_ms']:.1f} |"
                )
                lines.append(line)
                print(line, flush=True)
    if args.out:
        with open(args.out, "w") as f:
            f.write(f"# kNN index benchmark\n\n{describe_machine()}\n\n")
            f.write(f"Batch {BATCH}, k = {K}, one FIFO insert + one batch query per iteration, ring pre-filled.\n\n")
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
