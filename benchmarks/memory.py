"""Peak resident memory of one training run, each learner in a fresh process (so that one's imports and
allocations never count for another): stable-baselines3's TD3 imports stable-baselines3 only.

    python benchmarks/memory.py --steps 20000 --buffer 1000000 --algos td3 lsdpg

Setup: Pendulum-v1, 64-64 networks, one torch thread; the peak is ``ru_maxrss`` at the end of ``learn``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = """
import json, os, resource, sys
import torch as th
th.set_num_threads(1)
algo, steps, buffer = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
def rss():
    with open(f"/proc/{os.getpid()}/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS"))
if algo == "td3":
    from stable_baselines3 import TD3 as cls
    extra = {"learning_starts": 100}
else:
    from lipsafe import LSDPG as cls
    extra = {}
imported = rss()
model = cls("MlpPolicy", "Pendulum-v1", buffer_size=buffer, policy_kwargs={"net_arch": [64, 64]}, seed=0, **extra)
built = rss()
model.learn(steps)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"algo": algo, "steps": steps, "buffer": buffer, "imported_mib": round(imported, 1),
                  "built_mib": round(built, 1), "peak_mib": round(peak, 1)}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--buffer", type=int, default=1_000_000)
    parser.add_argument("--algos", nargs="+", default=["td3", "lsdpg"])
    args = parser.parse_args()
    rows = []
    for algo in args.algos:
        command = [sys.executable, "-c", CHILD, algo, str(args.steps), str(args.buffer)]
        out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    if len(rows) > 1:
        print(f"peak ratio {rows[1]['algo']}/{rows[0]['algo']}: {rows[1]['peak_mib'] / rows[0]['peak_mib']:.3f}")


if __name__ == "__main__":
    main()
