"""Memory and sampling cost of frame replay buffers at 10⁵ stored frames (issue 24).

For each frame side and ``optimize_memory_usage`` setting, a fresh process fills SB3's ``ReplayBuffer``
or lipsafe's ``NeighbourReplayBuffer`` with ``--frames`` PixelPoint-v0 frames (grayscale, one channel;
trajectories of a noisy goal-seeking controller, so consecutive frames are alike, as in replay data),
builds the neighbour index, and reports the arrays' bytes, the process's peak resident memory above
its baseline, and the mean time of ``sample(256)`` (with the 16 nearest frames of each sampled one for
the neighbour buffer). Three-channel frames store three times the observation bytes; the keys then
hold at most 64 block averages either way (lipsafe.common.observations.image_pool).

    python benchmarks/image_memory.py [--frames 100000] [--sizes 36 84] [--out benchmarks/results/image_memory.md]

Everything runs on one core (OMP_NUM_THREADS=1, torch.set_num_threads(1)).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import resource
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch as th
from gymnasium import spaces
from provenance import git_commit

BATCH, K, SAMPLES = 256, 16, 30


def trajectory_frames(n: int, size: int, seed: int = 0):
    """``n`` consecutive PixelPoint-v0 frames (50-step episodes of ``a = clip(2 (g − p) + noise)``)."""
    from lipsafe.envs import PixelPointEnv

    env = PixelPointEnv(size=size)
    rng = np.random.default_rng(seed)
    frame, _ = env.reset(seed=seed)
    for t in range(n):
        action = np.clip(2.0 * (env.goal - env.state) + rng.normal(0.0, 0.7, 2), -1.0, 1.0)
        nxt, reward, terminated, _, _ = env.step(action)
        done = terminated or (t + 1) % 50 == 0
        yield frame, nxt, action, reward, terminated
        frame = env.reset()[0] if done else nxt


def measure(args: tuple[str, int, bool, int]) -> dict:
    kind, size, optimize, n = args
    th.set_num_threads(1)
    from stable_baselines3.common.buffers import ReplayBuffer

    from lipsafe import NeighbourReplayBuffer

    space = spaces.Box(0, 255, (size, size, 1), np.uint8)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    common = dict(optimize_memory_usage=optimize, handle_timeout_termination=not optimize)
    if kind == "sb3":
        buffer = ReplayBuffer(n, space, action_space, device="cpu", **common)
    else:
        buffer = NeighbourReplayBuffer(n, space, action_space, device="cpu", n_neighbours=K, **common)
    start = time.perf_counter()
    for frame, nxt, action, reward, done in trajectory_frames(n, size):
        buffer.add(frame[None], nxt[None], action[None], np.array([reward]), np.array([done]), [{}])
    fill_s = time.perf_counter() - start
    np.random.seed(0)  # noqa: NPY002 - SB3 buffers sample from the global generator
    buffer.sample(BATCH)  # builds the index (neighbour buffer)
    start = time.perf_counter()
    for _ in range(SAMPLES):
        buffer.sample(BATCH)
    sample_ms = (time.perf_counter() - start) / SAMPLES * 1e3
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    obs_bytes = buffer.observations.nbytes + (0 if optimize else buffer.next_observations.nbytes)
    keys = getattr(buffer, "_keys", None)
    return dict(
        kind=kind,
        size=size,
        optimize=optimize,
        frames=n,
        obs_mib=obs_bytes / 2**20,
        keys_mib=0.0 if keys is None else keys.nbytes / 2**20,
        rss_mib=(peak - base) / 1024,
        fill_s=fill_s,
        sample_ms=sample_ms,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--sizes", type=int, nargs="+", default=[36, 84])
    parser.add_argument("--out", default="benchmarks/results/image_memory.md")
    args = parser.parse_args()
    configs = [(kind, size, optimize, args.frames) for size in args.sizes for optimize in (False, True)
               for kind in ("sb3", "lipsafe")]  # fmt: skip
    context = multiprocessing.get_context("spawn")
    rows = []
    for config in configs:  # one fresh process each: its peak memory is its own
        with context.Pool(1) as pool:
            row = pool.apply(measure, (config,))
        print(row, flush=True)
        rows.append(row)
    lines = [
        "# Frame replay buffers at 10⁵ frames: memory and sampling cost",
        "",
        f"`python benchmarks/image_memory.py --frames {args.frames} --sizes {' '.join(map(str, args.sizes))}` "
        f"at commit `{git_commit()}` on {platform.processor() or platform.machine()}, one core. Grayscale "
        "PixelPoint-v0 frames (one channel); `sample(256)` with the 16 nearest frames for lipsafe's buffer.",
        "",
        "| frame | optimize_memory_usage | buffer | observations MiB | keys MiB | peak RSS above baseline MiB "
        "| fill s | sample(256) ms |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        name = "SB3 ReplayBuffer" if row["kind"] == "sb3" else "NeighbourReplayBuffer"
        lines.append(
            f"| {row['size']}×{row['size']}×1 | {row['optimize']} | {name} | {row['obs_mib']:.0f} | "
            f"{row['keys_mib']:.1f} | {row['rss_mib']:.0f} | {row['fill_s']:.1f} | {row['sample_ms']:.1f} |"
        )
    with open(args.out, "w") as handle:
        handle.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
