"""What a saved SafeLSDPG carries for its deployed shield: the zip's size with and without the transitions its
margin certificate reads (``save(..., exclude=["deployment_data"])``), after the zoo's training of a task.

    python benchmarks/deployment_size.py --env CliffEdge-v0 --steps 10000
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import torch as th


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CliffEdge-v0")
    parser.add_argument("--steps", type=int, default=None, help="training steps (default: the zoo entry's)")
    args = parser.parse_args()
    th.set_num_threads(1)
    from zoo.cli import get_algo
    from zoo.experiment import build_model, load_checked_config, make_env

    spec = get_algo("safe_lsdpg")
    config = load_checked_config(spec, args.env, overrides={} if args.steps is None else {"n_timesteps": args.steps})
    model = build_model(spec, config, make_env(config, 1, 0), 0, None, device="cpu", verbose=0)
    model.learn(config.n_timesteps)
    with tempfile.TemporaryDirectory() as folder:
        model.save(Path(folder) / "with")
        model.save(Path(folder) / "without", exclude=["deployment_data"])
        sizes = {name: (Path(folder) / f"{name}.zip").stat().st_size for name in ("with", "without")}
    rows = model.replay_buffer.size_live()
    print(json.dumps({
        "env": args.env, "steps": config.n_timesteps, "rows": rows, "zip_bytes": sizes["with"],
        "zip_bytes_without_data": sizes["without"], "bytes_per_row": (sizes["with"] - sizes["without"]) / rows,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
