"""Fill a suite's cells with runs already measured under another label or suite, where the run is the same.

A run is determined by its environment, seed, budget and resolved settings; the benchmark's key also
holds the suite's label (``zoo.benchmark.Cell.key``), so a run measured as a variant (``lsdpg_l50``) is
not found once a zoo default changes to that variant's settings. This copies every source run whose
(environment, seed, budget, settings without ``variant_of``) equal a cell's into the suite's
``runs.jsonl`` under that cell's label and key, marked ``adopted_from`` (the source label), and skips
cells that already have a run. Nothing is re-run and no number changes.

    python benchmarks/adopt_runs.py --suite mujoco -o benchmarks/results/mujoco \\
        --from benchmarks/results/mujoco/runs.jsonl benchmarks/results/mujoco_walker2d/runs.jsonl
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from zoo.benchmark import _cells, _check_cells, load_suite, read_runs


def _identity(env: str, seed: int, n_timesteps: int | None, settings: dict) -> str:
    plain = {k: v for k, v in settings.items() if k != "variant_of"}
    return json.dumps([env, seed, n_timesteps, plain], sort_keys=True)


def adopt(suite_name: str, folder: Path, sources: list[Path], dry_run: bool = False) -> list[dict]:
    suite = load_suite(suite_name)
    cells = _cells(suite)
    _check_cells(cells)
    target = folder / "runs.jsonl"
    have = {r["key"] for r in read_runs(target)} if target.exists() else set()
    measured: dict[str, dict] = {}
    for source in sources:
        for run in read_runs(source):
            if "failed" not in run and "settings" in run:  # the newest of identical runs wins
                measured[_identity(run["env"], run["seed"], run["n_timesteps"], run["settings"])] = run
    adopted = []
    for cell in cells:
        run = measured.get(_identity(cell.env_id, cell.seed, cell.n_timesteps, cell.settings))
        if cell.key in have or run is None:
            continue
        adopted.append({**run, "algo": cell.algo, "key": cell.key, "settings": cell.settings,
                        "adopted_from": run.get("adopted_from", run["algo"])})  # fmt: skip
        have.add(cell.key)
    if not dry_run:
        folder.mkdir(parents=True, exist_ok=True)
        with target.open("a") as fh:
            fh.writelines(json.dumps(row) + "\n" for row in adopted)
    return adopted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", required=True, help="a suite name (zoo/suites) or YAML path")
    parser.add_argument("-o", "--output", type=Path, required=True, help="the suite's results folder")
    parser.add_argument("--from", dest="sources", type=Path, nargs="+", required=True, help="runs.jsonl files")
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args()
    for row in adopt(args.suite, args.output, args.sources, args.dry_run):
        print(f"{row['algo']:14s} {row['env']:16s} seed {row['seed']}  <- {row['adopted_from']} ({row['commit']})")


if __name__ == "__main__":
    main()
