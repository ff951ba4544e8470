"""The certified Lipschitz constant of every LSDPG actor a suite trained, beside its return: loads each run's
final model (``run_dir`` of ``runs.jsonl``) and computes ``actor.certified_lipschitz()`` from its weights.

    python benchmarks/certified_constants.py benchmarks/results/mujoco          # writes certified.md there
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch as th


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", help="a suite's results folder (with runs.jsonl)")
    args = parser.parse_args()
    th.set_num_threads(1)
    from lipsafe import LSDPG
    from zoo.benchmark import read_runs

    folder = Path(args.folder)
    runs = read_runs(folder / "runs.jsonl")
    lines = ["| env | algo | seed | return | certified actor constant | commit |", "|---|---|---|---|---|---|"]
    finite = total = 0
    for run in runs:
        if run.get("settings", {}).get("variant_of", run["algo"]) not in ("lsdpg", "safe_lsdpg"):
            continue
        path = Path(run["run_dir"]) / f"{run['env']}.zip"
        if not path.is_file():
            lines.append(f"| {run['env']} | {run['algo']} | {run['seed']} | {run['return']:.1f} | (model not here) | |")
            continue
        bound = LSDPG.load(path, device="cpu").actor.certified_lipschitz()
        total += 1
        finite += bound is not None and math.isfinite(bound)
        lines.append(f"| {run['env']} | {run['algo']} | {run['seed']} | {run['return']:.1f} | {bound:.2f} | "
                     f"{run['commit']} |")  # fmt: skip
    text = "\n".join([f"# Certified actor constants of `{folder.name}`", "",
                      f"`python benchmarks/certified_constants.py {folder}`: {finite} of {total} finite.", "",
                      *lines, ""])  # fmt: skip
    (folder / "certified.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
