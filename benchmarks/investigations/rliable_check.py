"""zoo/statistics.py's aggregate IQM against rliable's (Agarwal et al. 2021), on committed suites' runs.

rliable is not a dependency: 1.2.0 installs beside numpy 2.4 but does not import beside pandas 3 (arch 7.2
raises a TypeError in pandas' ``deprecate_kwarg``); with ``pandas<3`` it does. Run it in a scratch venv:

    pip install rliable==1.2.0 "pandas<3"
    python benchmarks/investigations/rliable_check.py mujoco safe_improvement safe_improvement_margin

For each algorithm: its pooled normalised-score IQM and 95 % stratified bootstrap interval, by the zoo and by
rliable (2000 resamples each), and rliable's verdict where the runs per task differ (it takes one
``(runs, tasks)`` matrix per algorithm).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from rliable import library, metrics

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from zoo.statistics import aggregate_iqm, normalised_scores  # noqa: E402


def main(suites: list[str]) -> None:
    for suite in suites:
        lines = (ROOT / "benchmarks" / "results" / suite / "runs.jsonl").read_text().splitlines()
        runs = [run for run in map(json.loads, lines) if "return" in run]
        print(f"== {suite}")
        for algo, per_task in normalised_scores(runs).items():
            ours = aggregate_iqm(per_task)
            counts = sorted({len(v) for v in per_task.values()})
            line = f"{algo:40s} runs/task {counts} zoo {ours[0]:.4f} [{ours[1]:.4f}, {ours[2]:.4f}]"
            if len(counts) == 1:
                matrix = np.stack([per_task[task] for task in sorted(per_task)], axis=1)
                point, interval = library.get_interval_estimates(
                    {algo: matrix}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=2000
                )
                line += f" | rliable {point[algo][0]:.4f} [{interval[algo][0, 0]:.4f}, {interval[algo][1, 0]:.4f}]"
            else:
                line += " | rliable: needs the same number of runs on every task"
            print(line)


if __name__ == "__main__":
    main(sys.argv[1:] or ["mujoco", "safe_improvement", "safe_improvement_margin"])
