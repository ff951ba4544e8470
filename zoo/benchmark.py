"""Train every algorithm on every environment for several seeds and tabulate what it cost.

Writes ``benchmark.md`` and ``benchmark.csv`` (final deterministic return, training cost, random
actions executed, wall time; mean ± std over seeds) and the plots of :mod:`zoo.plot` into the
output folder; the runs themselves are ordinary run folders under ``<log_folder>/<algo>/``.
"""

from __future__ import annotations

import csv
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy

from zoo.experiment import TrainOptions, load_checked_config, make_env, normalized_env, train_run
from zoo.plot import plot_groups
from zoo.registry import get_algo

COLUMNS = ("algo", "env", "seeds", "return", "cumulative_cost", "violating_episodes", "random_actions", "wall_time_s")


def _commit() -> str:
    try:
        command = ["git", "rev-parse", "--short", "HEAD"]
        out = subprocess.run(command, capture_output=True, text=True, check=False, cwd=Path(__file__).parent)
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _mean_std(values: list[float], digits: int = 2) -> str:
    return f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f}"


def benchmark(
    algos: list[str],
    envs: list[str],
    seeds: int,
    n_timesteps: int | None,
    options: TrainOptions,
    out_dir: Path,
    eval_episodes: int = 10,
) -> list[dict[str, str]]:
    specs = [get_algo(a) for a in algos]  # fail on a bad name before training anything
    overrides = {} if n_timesteps is None else {"n_timesteps": n_timesteps}
    # Every cell's config is checked before anything trains.
    configs = {(s.name, e): load_checked_config(s, e, overrides=overrides) for s in specs for e in envs}
    rows, groups = [], {}
    for spec in specs:
        for env_id in envs:
            config = configs[(spec.name, env_id)]
            results = []
            for seed in range(seeds):
                run = train_run(spec, config, replace(options, seed=seed, eval_freq=-1, args={"benchmark_seed": seed}))
                eval_env = normalized_env(make_env(config, 1, 10_000 + seed), config, None, training=False)
                if config.normalize is not None:  # evaluate with the training statistics
                    eval_env.obs_rms = run.model.get_vec_normalize_env().obs_rms
                mean_return, _ = evaluate_policy(run.model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
                eval_env.close()
                results.append({"return": mean_return, **run.safety, "wall_time_s": run.wall_time_s})
                groups.setdefault(f"{spec.name} {env_id}", []).append(run.save_path)
            rows.append(
                {
                    "algo": spec.name,
                    "env": env_id,
                    "seeds": str(seeds),
                    "return": _mean_std([r["return"] for r in results]),
                    "cumulative_cost": _mean_std([r["cumulative_cost"] for r in results], 1),
                    "violating_episodes": _mean_std([r["violating_episodes"] for r in results], 1),
                    "random_actions": _mean_std([r["random_actions"] for r in results], 0),
                    "wall_time_s": _mean_std([r["wall_time_s"] for r in results], 1),
                }
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / "benchmark.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    steps = "per-entry n_timesteps" if n_timesteps is None else f"{n_timesteps} steps"
    lines = [
        "# lipsafe-zoo benchmark",
        "",
        f"Commit {_commit()}; {seeds} seed(s) per cell, {steps}; return: mean over {eval_episodes} deterministic "
        "evaluation episodes after training, then mean ± std over seeds; cost and random actions: over training.",
        "",
        "| " + " | ".join(COLUMNS) + " |",
        "|" + "---|" * len(COLUMNS),
        *("| " + " | ".join(row[c] for c in COLUMNS) + " |" for row in rows),
        "",
        "![learning curves](learning_curves.png) ![cumulative cost](cumulative_cost.png)",
        "",
    ]
    (out_dir / "benchmark.md").write_text("\n".join(lines))
    plot_groups(groups, out_dir, title=", ".join(envs))
    return rows
