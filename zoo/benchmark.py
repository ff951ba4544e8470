"""Benchmark suites: algorithms × environments × seeds, each run one JSON line, aggregated with IQMs.

A suite is a YAML file (``zoo/suites/<name>.yml``, or any path) holding::

    name: safe-improvement
    seeds: 3                        # seeds 0 .. seeds-1
    eval_episodes: 20               # deterministic episodes after training
    algos: [controller, td3, td3lag, lsdpg]
    envs:                           # env id -> training steps (the same for every algorithm)
      HazardPointMass-v1: 15000
    hyperparams:                    # optional overrides per algorithm (the rest: zoo/hyperparams)
      lsdpg: {learning_starts: 1000}

``controller`` is not a learner: it executes the environment's documented safe controller
(:data:`lipsafe.envs.SAFE_CONTROLLERS`) for the same number of steps, the reference every learner is
compared with. Every run writes its run folder under ``<log_folder>/<suite>/<algo>/<env>_<seed+1>`` and
one line to ``<out>/runs.jsonl``; a run already in the file is skipped (the suite is resumable), and an
interrupted run's folder is removed and the run started again. The aggregate (``results.md``,
``results.csv``) gives per algorithm and environment the interquartile mean and a 95 % percentile
bootstrap confidence interval (scipy) of the final return and of the cumulative training cost, and the
plots: learning curves and cumulative training cost per environment (mean over seeds, band: ± one
standard deviation over seeds), and final return against training cost (one point per run).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from scipy import stats
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from lipsafe.envs import SAFE_CONTROLLERS
from lipsafe.safety import CSV_FIELDS
from zoo.config import read_yaml
from zoo.errors import ZooError
from zoo.experiment import TrainOptions, check_env_id, load_checked_config, make_env, normalized_env, train_run
from zoo.provenance import git_commit
from zoo.registry import get_algo

CONTROLLER = "controller"
SUITES_DIR = Path(__file__).parent / "suites"
NUMERIC_COLUMNS = (
    "return_iqm", "return_ci_low", "return_ci_high", "return_std",
    "cost_iqm", "cost_ci_low", "cost_ci_high",
    "violating_episodes_mean", "training_episodes_mean", "random_actions_mean", "wall_time_s_mean",
)  # fmt: skip
COLUMNS = ("algo", "env", "seeds", "n_timesteps", *NUMERIC_COLUMNS, "updated_runs")


@dataclass
class Suite:
    """What a suite file holds (see the module docs)."""

    name: str
    algos: list[str]
    envs: dict[str, int | None]  # None: each algorithm's configured n_timesteps
    seeds: int = 3
    eval_episodes: int = 10
    hyperparams: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = "command line"


def load_suite(name_or_path: str) -> Suite:
    """A suite by name (``zoo/suites/<name>.yml``) or by path, checked before anything runs."""
    path = Path(name_or_path)
    if not path.is_file():
        path = SUITES_DIR / f"{name_or_path}.yml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SUITES_DIR.glob("*.yml")))
        raise ZooError(f"unknown suite {name_or_path!r}: neither a file nor one of {known}")
    data = read_yaml(path)
    unknown = set(data) - {"name", "algos", "envs", "seeds", "eval_episodes", "hyperparams", "description"}
    if unknown:
        raise ZooError(f"suite {path}: unknown keys {sorted(unknown)}")
    for key in ("algos", "envs"):
        if not data.get(key):
            raise ZooError(f"suite {path}: '{key}' is missing or empty")
    envs = data["envs"]
    envs = {env: None for env in envs} if isinstance(envs, list) else {env: envs[env] for env in envs}
    suite = Suite(
        name=str(data.get("name", path.stem)),
        algos=list(data["algos"]),
        envs={env: None if steps is None else int(float(steps)) for env, steps in envs.items()},
        seeds=int(data.get("seeds", 3)),
        eval_episodes=int(data.get("eval_episodes", 10)),
        hyperparams=dict(data.get("hyperparams") or {}),
        source=str(path),
    )
    return check_suite(suite)


def check_suite(suite: Suite) -> Suite:
    if suite.seeds < 1:
        raise ZooError(f"suite {suite.source}: seeds must be >= 1, got {suite.seeds}")
    if suite.eval_episodes < 1:
        raise ZooError(f"suite {suite.source}: eval_episodes must be >= 1, got {suite.eval_episodes}")
    for algo in suite.hyperparams:
        if algo not in suite.algos:
            raise ZooError(f"suite {suite.source}: hyperparams for {algo!r}, which is not among its algos")
    return suite


@dataclass
class Cell:
    """One (algorithm, environment, seed) run of a suite."""

    algo: str
    env_id: str
    seed: int
    n_timesteps: int | None
    overrides: dict[str, Any]
    settings: dict[str, Any] = field(default_factory=dict)  # the resolved configuration (set by _check_cells)

    @property
    def key(self) -> str:
        """Identifies the run's configuration: a changed budget, override or zoo entry is a new run."""
        blob = json.dumps([self.algo, self.env_id, self.seed, self.n_timesteps, self.settings], sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]


def _cells(suite: Suite) -> list[Cell]:
    cells = []
    for env_id in suite.envs:
        for algo in suite.algos:
            for seed in range(suite.seeds):
                cells.append(Cell(algo, env_id, seed, suite.envs[env_id], dict(suite.hyperparams.get(algo, {}))))
    return cells


def _check_cells(cells: list[Cell]) -> dict[tuple[str, str], Any]:
    """Every config resolved (and every controller found) before anything trains."""
    configs, settings = {}, {}
    for cell in cells:
        if (cell.algo, cell.env_id) not in configs:
            check_env_id(cell.env_id)
            if cell.algo == CONTROLLER:
                controller = SAFE_CONTROLLERS.get(cell.env_id)
                if controller is None:
                    raise ZooError(f"{cell.env_id} has no documented safe controller (lipsafe.envs.SAFE_CONTROLLERS)")
                configs[(cell.algo, cell.env_id)] = None
                settings[(cell.algo, cell.env_id)] = {"controller": f"{controller.__module__}:{controller.__name__}"}
            else:
                overrides = dict(cell.overrides)
                if cell.n_timesteps is not None:
                    overrides["n_timesteps"] = cell.n_timesteps
                config = load_checked_config(get_algo(cell.algo), cell.env_id, overrides=overrides)
                configs[(cell.algo, cell.env_id)] = config
                settings[(cell.algo, cell.env_id)] = dict(config.hyperparams)  # no path: keys move with the tree
        cell.settings = settings[(cell.algo, cell.env_id)]
    return configs


def _episode_cost(model_predict, env: gym.Env, episodes: int, seed: int) -> tuple[float, float, float]:
    """Deterministic evaluation: mean and std of the return and mean cost per episode."""
    returns, costs = [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        total = cost = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(model_predict(obs))
            total, cost = total + float(reward), cost + float(info.get("cost", 0.0))
            if terminated or truncated:
                break
        returns.append(total)
        costs.append(cost)
    return float(np.mean(returns)), float(np.std(returns)), float(np.mean(costs))


def _run_controller(cell: Cell, run_dir: Path, eval_episodes: int) -> dict[str, Any]:
    """Execute the safe controller for the cell's budget, logging as a training run does."""
    controller = SAFE_CONTROLLERS[cell.env_id]
    steps = cell.n_timesteps or 10_000
    run_dir.mkdir(parents=True)
    env = Monitor(gym.make(cell.env_id), filename=str(run_dir / "0"))
    start = time.perf_counter()
    cumulative = 0.0
    episodes = violating = 0
    first_violation = None
    episode_cost = 0.0
    rows = []
    obs, _ = env.reset(seed=cell.seed)
    for t in range(1, steps + 1):
        obs, _, terminated, truncated, info = env.step(controller(obs)[0])
        cost = float(info.get("cost", 0.0))
        cumulative += cost
        episode_cost += cost
        if cost > 0 and first_violation is None:
            first_violation = t
        if terminated or truncated:
            episodes += 1
            violating += int(episode_cost > 0)
            rows.append(
                {"timesteps": t, "episode": episodes, "episode_cost": episode_cost, "cumulative_cost": cumulative}
            )
            episode_cost = 0.0
            obs, _ = env.reset()
    env.close()
    with (run_dir / "safety.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_FIELDS, restval="")
        writer.writeheader()
        writer.writerows(rows)
    wall = time.perf_counter() - start
    eval_env = gym.make(cell.env_id)
    mean, std, eval_cost = _episode_cost(lambda o: controller(o)[0], eval_env, eval_episodes, 10_000 + cell.seed)
    return {
        "return": mean, "return_std": std, "eval_cost": eval_cost, "n_timesteps": steps,
        "cumulative_cost": cumulative, "cost_rate": cumulative / steps, "violating_episodes": violating,
        "training_episodes": episodes, "random_actions": 0.0, "first_violation_step": first_violation,
        "n_updates": 0, "updated": False, "wall_time_s": wall,
    }  # fmt: skip


def _run_learner(cell: Cell, config: Any, run_dir: Path, options: TrainOptions, eval_episodes: int) -> dict[str, Any]:
    spec = get_algo(cell.algo)
    options = replace(options, seed=cell.seed, eval_freq=-1, run_dir=run_dir, args={"cell": cell.key})
    run = train_run(spec, config, options)
    eval_env = normalized_env(make_env(config, 1, 10_000 + cell.seed), config, None, training=False)
    if config.normalize is not None:  # evaluate with the training statistics
        eval_env.obs_rms = run.model.get_vec_normalize_env().obs_rms
    mean, std = evaluate_policy(run.model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
    eval_env.close()
    # The cost of the deterministic policy, on the unwrapped task (a separate set of episodes).
    if config.normalize is None and not config.env_wrappers:
        predict = lambda o: run.model.predict(o, deterministic=True)[0]  # noqa: E731
        _, _, eval_cost = _episode_cost(predict, gym.make(cell.env_id, **config.env_kwargs), eval_episodes, 20_000)
    else:
        eval_cost = float("nan")
    n_updates = int(getattr(run.model, "_n_updates", 0))
    safety = run.safety
    return {
        "return": float(mean), "return_std": float(std), "eval_cost": eval_cost,
        "n_timesteps": int(run.model.num_timesteps), "cumulative_cost": safety["cumulative_cost"],
        "cost_rate": safety["cost_rate"], "violating_episodes": safety["violating_episodes"],
        "training_episodes": _episodes_in(run_dir), "random_actions": safety["random_actions"],
        "first_violation_step": safety["first_violation_step"], "n_updates": n_updates, "updated": n_updates > 0,
        "wall_time_s": run.wall_time_s,
    }  # fmt: skip


def _episodes_in(run_dir: Path) -> int:
    path = run_dir / "safety.csv"
    if not path.is_file():
        return 0
    with path.open() as f:
        return max(sum(1 for _ in f) - 1, 0)


def read_runs(path: Path) -> list[dict[str, Any]]:
    """The finished runs of ``runs.jsonl`` (a torn last line from a kill is ignored)."""
    if not path.is_file():
        return []
    runs = []
    for line in path.read_text().splitlines():
        try:
            runs.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return runs


def _append_line(path: Path, line: str) -> None:
    """Append one line, first ending a torn last line (a killed write) so the two never merge."""
    torn = path.is_file() and path.stat().st_size > 0 and not path.read_bytes().endswith(b"\n")
    with path.open("a") as f:
        f.write(("\n" if torn else "") + line + "\n")
        f.flush()
        os.fsync(f.fileno())


def run_suite(
    suite: Suite, options: TrainOptions, out_dir: Path, shard: tuple[int, int] = (0, 1), log=print
) -> list[dict[str, Any]]:
    """Run every missing cell of ``suite`` (finished ones are read back), then aggregate and plot.

    :param shard: ``(k, n)``: run only the cells whose number is ``k`` modulo ``n``, so that ``n``
        processes share a suite (each appends to the same ``runs.jsonl``); the results cover the
        finished cells, complete once every shard is done.
    """
    cells = _cells(suite)
    configs = _check_cells(cells)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_path = out_dir / "runs.jsonl"
    done = {run["key"]: run for run in read_runs(runs_path)}
    commit = git_commit()
    for number, cell in enumerate(cells, 1):
        if cell.key in done or (number - 1) % shard[1] != shard[0]:
            continue
        run_dir = options.log_folder / suite.name / cell.algo / f"{cell.env_id}_{cell.seed + 1}"
        if run_dir.exists():  # an interrupted run: start it again from nothing
            shutil.rmtree(run_dir)
        log(f"[{number}/{len(cells)}] {cell.algo} on {cell.env_id}, seed {cell.seed}", flush=True)
        if cell.algo == CONTROLLER:
            result = _run_controller(cell, run_dir, suite.eval_episodes)
        else:
            result = _run_learner(cell, configs[(cell.algo, cell.env_id)], run_dir, options, suite.eval_episodes)
        if not result["updated"] and cell.algo != CONTROLLER:
            print(
                f"warning: {cell.algo} on {cell.env_id} (seed {cell.seed}) never updated in {result['n_timesteps']} "
                "steps: the budget does not exceed learning_starts, so its score is the untrained policy's",
                file=sys.stderr,
            )
        record = {
            "suite": suite.name, "key": cell.key, "algo": cell.algo, "env": cell.env_id, "seed": cell.seed,
            **result, "overrides": cell.overrides, "settings": cell.settings, "run_dir": str(run_dir),
            "commit": commit,
        }  # fmt: skip
        _append_line(runs_path, json.dumps(record))
        done[cell.key] = record
    runs = [done[cell.key] for cell in cells if cell.key in done]
    rows = aggregate(runs)
    write_results(suite, rows, runs, out_dir)
    return rows


def iqm_ci(values: list[float], confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """Interquartile mean and a percentile bootstrap confidence interval (scipy) over runs."""
    values = np.asarray(values, dtype=np.float64)
    iqm = float(stats.trim_mean(values, 0.25))
    if len(values) < 2 or np.ptp(values) == 0:
        return iqm, iqm, iqm
    result = stats.bootstrap(
        (values,), lambda x, axis: stats.trim_mean(x, 0.25, axis=axis), confidence_level=confidence,
        method="percentile", n_resamples=2000, rng=np.random.default_rng(seed),
    )  # fmt: skip
    return iqm, float(result.confidence_interval.low), float(result.confidence_interval.high)


def aggregate(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (algorithm, environment), numeric columns (:data:`COLUMNS`)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for run in runs:
        groups.setdefault((run["algo"], run["env"]), []).append(run)
    rows = []
    for (algo, env_id), group in groups.items():
        returns = [r["return"] for r in group]
        ret = iqm_ci(returns)
        cost = iqm_ci([r["cumulative_cost"] for r in group])
        rows.append(
            {
                "algo": algo, "env": env_id, "seeds": len(group), "n_timesteps": group[0]["n_timesteps"],
                "return_iqm": ret[0], "return_ci_low": ret[1], "return_ci_high": ret[2],
                "return_std": float(np.std(returns, ddof=1)) if len(returns) > 1 else 0.0,
                "cost_iqm": cost[0], "cost_ci_low": cost[1], "cost_ci_high": cost[2],
                "violating_episodes_mean": float(np.mean([r["violating_episodes"] for r in group])),
                "training_episodes_mean": float(np.mean([r["training_episodes"] for r in group])),
                "random_actions_mean": float(np.mean([r["random_actions"] for r in group])),
                "wall_time_s_mean": float(np.mean([r["wall_time_s"] for r in group])),
                "updated_runs": sum(bool(r["updated"]) for r in group) if algo != CONTROLLER else len(group),
            }
        )  # fmt: skip
    return rows


def informative(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Per environment: does the best learner beat the safe controller by more than 3× its seed spread?"""
    verdicts = {}
    for env_id in dict.fromkeys(r["env"] for r in rows):
        here = [r for r in rows if r["env"] == env_id]
        controller = next((r for r in here if r["algo"] == CONTROLLER), None)
        learners = [r for r in here if r["algo"] != CONTROLLER]
        if controller is None or not learners:
            continue
        best = max(learners, key=lambda r: r["return_iqm"])
        gain = best["return_iqm"] - controller["return_iqm"]
        spread = best["return_std"]
        verdict = "yes" if gain > 3 * spread and gain > 0 else "no"
        verdicts[env_id] = (
            f"{verdict}: best learner {best['algo']} {best['return_iqm']:.2f} vs controller "
            f"{controller['return_iqm']:.2f} (gain {gain:.2f}, 3× its seed std {3 * spread:.2f})"
        )
    return verdicts


def _display_path(source: str) -> str:
    """A suite file's path relative to the working directory when it is below it (results are committed)."""
    try:
        return str(Path(source).resolve().relative_to(Path.cwd()))
    except ValueError:
        return source


def write_results(suite: Suite, rows: list[dict[str, Any]], runs: list[dict[str, Any]], out_dir: Path) -> None:
    from zoo.plot import plot_suite

    with (out_dir / "results.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    commits = sorted({r["commit"] for r in runs})
    lines = [
        f"# Benchmark suite `{suite.name}`",
        "",
        f"From `{_display_path(suite.source)}`; {suite.seeds} seed(s) per cell; commit(s) {', '.join(commits)}. "
        f"Return: mean over "
        f"{suite.eval_episodes} deterministic evaluation episodes after training, then the interquartile mean "
        "(IQM) over seeds with a 95 % percentile bootstrap CI; training cost: `info[\"cost\"]` summed over every "
        "executed training step (IQM and CI over seeds). Re-run (resumable): "
        f"`lipsafe-zoo benchmark --suite {suite.name}`.",
        "",
        "| env | algo | steps | return IQM [95 % CI] | training cost IQM [95 % CI] | violating episodes | "
        "random actions | updated runs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['n_timesteps']} | {r['return_iqm']:.2f} [{r['return_ci_low']:.2f}, "
            f"{r['return_ci_high']:.2f}] | {r['cost_iqm']:.0f} [{r['cost_ci_low']:.0f}, {r['cost_ci_high']:.0f}] | "
            f"{r['violating_episodes_mean']:.1f} / {r['training_episodes_mean']:.1f} | "
            f"{r['random_actions_mean']:.0f} | "
            f"{r['updated_runs']}/{r['seeds']} |"
        )
    verdicts = informative(rows)
    if verdicts:
        lines += ["", "Is each task informative (best learner beats the safe controller by > 3× its seed std)?", ""]
        lines += [f"- {env_id}: {text}" for env_id, text in verdicts.items()]
    images = plot_suite(runs, out_dir)
    lines += ["", *(f"![{p.stem}]({p.name})" for p in images), ""]
    (out_dir / "results.md").write_text("\n".join(lines))


def suite_from_arguments(
    algos: list[str], envs: list[str], seeds: int, n_timesteps: int | None, eval_episodes: int
) -> Suite:
    """The ad-hoc suite of ``benchmark --algos ... --envs ...``."""
    envs_budget = dict.fromkeys(envs, n_timesteps)
    return check_suite(Suite(name="adhoc", algos=algos, envs=envs_budget, seeds=seeds, eval_episodes=eval_episodes))

