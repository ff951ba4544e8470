"""The certified Lipschitz constant of every LSDPG actor a suite trained, beside its return: loads each run's
final model (``run_dir`` of ``runs.jsonl``) and computes ``actor.certified_lipschitz()`` from its weights.

    python benchmarks/certified_constants.py benchmarks/results/mujoco          # writes certified.md there

Only the runs of the suite's current configuration count (as in its tables: ``results_page.suite_runs``).
Each constant is kept in ``certified.jsonl`` by run key once computed: a later run of the same cell
under another configuration writes its model to the same ``run_dir``, and the earlier model is gone. A
model whose actor bound differs from its run's settings is such a later one, and is not read as this run's.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch as th
from results_page import suite_runs


def _target(settings: dict) -> float | None:
    return (settings.get("policy_kwargs") or {}).get("lipschitz_actor", 20.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", help="a suite's results folder (with runs.jsonl)")
    args = parser.parse_args()
    th.set_num_threads(1)
    from lipsafe import LSDPG

    folder = Path(args.folder)
    cache_path = folder / "certified.jsonl"
    cache = {}
    if cache_path.exists():
        cache = {row["key"]: row for row in map(json.loads, cache_path.read_text().splitlines()) if row}
    lines = ["| env | algo | seed | return | certified actor constant | commit |", "|---|---|---|---|---|---|"]
    finite = total = 0
    runs = sorted(suite_runs(folder), key=lambda r: (r["env"], r["algo"], r["seed"]))
    for run in runs:
        if run.get("settings", {}).get("variant_of", run["algo"]) not in ("lsdpg", "safe_lsdpg"):
            continue
        bound = cache.get(run["key"], {}).get("certified_actor_lipschitz")
        if bound is None:
            path = Path(run["run_dir"]) / f"{run['env']}.zip"
            model = LSDPG.load(path, device="cpu") if path.is_file() else None
            if model is None or model.policy_kwargs.get("lipschitz_actor", 20.0) != _target(run["settings"]):
                why = "model not here" if model is None else "model overwritten by a later run"
                lines.append(f"| {run['env']} | {run['algo']} | {run['seed']} | {run['return']:.1f} | ({why}) | |")
                continue
            bound = model.actor.certified_lipschitz()
            cache[run["key"]] = {"key": run["key"], "env": run["env"], "seed": run["seed"], "commit": run["commit"],
                                 "certified_actor_lipschitz": bound}  # fmt: skip
        total += 1
        finite += bound is not None and math.isfinite(bound)
        lines.append(f"| {run['env']} | {run['algo']} | {run['seed']} | {run['return']:.1f} | {bound:.2f} | "
                     f"{run['commit']} |")  # fmt: skip
    cache_path.write_text("".join(json.dumps(row) + "\n" for row in cache.values()))
    text = "\n".join([f"# Certified actor constants of `{folder.name}`", "",
                      f"`python benchmarks/certified_constants.py {folder}`: {finite} of {total} finite.", "",
                      *lines, ""])  # fmt: skip
    (folder / "certified.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
