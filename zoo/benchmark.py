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
    variants:                       # optional: labelled settings of a registered algorithm
      td3_zoo: {algo: td3, hyperparams: {noise_std: 0.1}, seeds: 3}   # seeds: this label's own count
      td3: {algo: td3, seeds: 10}   # named as its algorithm: only the seed count (the runs stay td3's own)
    eval_freq: 1000                 # optional: evaluate every N training steps (curves, success rate)
    gym_packages: [mytasks]         # optional: modules that register the suite's environments (the working
                                    # folder's too; imported in Ray workers as well), as --gym-packages
    conf: {lsdpg: mytasks.yml}      # optional: an algorithm's hyperparameter file (relative to the suite file)
    peer: td3                       # optional: the algorithm the probability of improvement compares the
                                    # others with (default td3lag, where the suite runs it)

``controller`` is not a learner: it executes the environment's documented safe controller
(:data:`lipsafe.envs.SAFE_CONTROLLERS`) for the same number of steps, the reference every learner is
compared with; nor is ``reference``, the task's documented *safe reference*
(:data:`lipsafe.envs.SAFE_REFERENCES`: the best policy of a stated family that pays no cost), against which
the tables report the share of the safe gap each learner closes, ``(R − R_controller) / (R_reference −
R_controller)`` (a task without one has no ``reference`` cell). Every run writes its run folder under
``<log_folder>/<suite>/<algo>/<env>_<seed+1>`` and one line to ``<out>/runs.jsonl``; a run already in the
file is skipped (the suite is resumable), and an interrupted run's folder is removed and the run started
again. The aggregate (``results.md``, ``results.csv``) gives per algorithm and environment the
interquartile mean and a 95 % percentile
bootstrap confidence interval (scipy) of the final return and of the cumulative training cost, and the
plots: learning curves and cumulative training cost per environment (mean over seeds, band: ± one
standard deviation over seeds), and final return against training cost (one point per run).

Goal tasks (an ``info["is_success"]``, as gymnasium-robotics reports): each run also records the
final success rate over its evaluation episodes, and with ``eval_freq`` the evaluation curve (steps,
mean return, success rate) and the first step at which the success rate reached 0.9; the aggregate
adds the success rate's IQM and CI and the plots a success-rate panel.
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
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from tqdm import tqdm

from lipsafe.envs import SAFE_CONTROLLERS, SAFE_REFERENCES
from lipsafe.safety import CSV_FIELDS, Deployed, episode_returns_and_costs
from zoo.config import load_config, read_yaml
from zoo.errors import ZooError
from zoo.experiment import TrainOptions, check_env_id, load_checked_config, make_env, normalized_env, train_run
from zoo.packages import GYM_PACKAGES, import_gym_packages
from zoo.provenance import git_commit
from zoo.registry import get_algo
from zoo.report import CONTROLLER, REFERENCE, aggregate, iqm_ci, write_results
from zoo.stopping import running_elsewhere
from zoo.suite import Suite

__all__ = ["CONTROLLER", "Suite", "aggregate", "iqm_ci", "load_suite", "read_runs", "run_suite"]

SUITES_DIR = Path(__file__).parent / "suites"


def load_suite(name_or_path: str) -> Suite:
    """A suite by name (``zoo/suites/<name>.yml``) or by path, checked before anything runs."""
    path = Path(name_or_path)
    if not path.is_file():
        path = SUITES_DIR / f"{name_or_path}.yml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in SUITES_DIR.glob("*.yml")))
        raise ZooError(f"unknown suite {name_or_path!r}: neither a file nor one of {known}")
    data = read_yaml(path)
    unknown = set(data) - {
        "name",
        "algos",
        "envs",
        "seeds",
        "eval_episodes",
        "hyperparams",
        "variants",
        "description",
        "eval_freq",
        "gym_packages",
        "conf",
        "peer",
    }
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
        variants=dict(data.get("variants") or {}),
        eval_freq=int(float(data.get("eval_freq", 0))),
        source=str(path),
        gym_packages=_package_list(data.get("gym_packages"), path),
        conf=_conf_files(data.get("conf"), path),
        peer=None if data.get("peer") is None else str(data["peer"]),
    )
    import_gym_packages(suite.gym_packages, suite.packages_folder)  # before the cells' environments are checked
    return check_suite(suite)


def _conf_files(value: Any, path: Path) -> dict[str, str]:
    """``conf: {algo: file}``: the hyperparameter files of the suite's own tasks, relative to the suite file."""
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
        raise ZooError(f"suite {path}: conf must map algorithms to hyperparameter files, got {value!r}")
    files = {str(algo): str((path.parent / file).resolve()) for algo, file in value.items()}
    for algo, file in files.items():
        if not Path(file).is_file():
            raise ZooError(f"suite {path}: conf for {algo!r}: no file {file}")
    return files


def _package_list(value: Any, path: Path) -> list[str]:
    if value is None:
        return []
    items = [value] if isinstance(value, str) else value
    if not isinstance(items, list) or not all(isinstance(item, str) and item for item in items):
        raise ZooError(f"suite {path}: gym_packages must be a module name or a list of them, got {value!r}")
    return list(items)


def check_suite(suite: Suite) -> Suite:
    if suite.seeds < 1:
        raise ZooError(f"suite {suite.source}: seeds must be >= 1, got {suite.seeds}")
    if suite.eval_episodes < 1:
        raise ZooError(f"suite {suite.source}: eval_episodes must be >= 1, got {suite.eval_episodes}")
    if suite.eval_freq < 0:
        raise ZooError(
            f"suite {suite.source}: eval_freq must be >= 0 (0: evaluate only after training), got {suite.eval_freq}"
        )
    if suite.peer is not None and suite.peer not in suite.algos:
        raise ZooError(f"suite {suite.source}: peer {suite.peer!r} is not among its algos {suite.algos}: name one")
    for algo in suite.hyperparams:
        if algo not in suite.algos:
            raise ZooError(f"suite {suite.source}: hyperparams for {algo!r}, which is not among its algos")
    for label, variant in suite.variants.items():
        if not isinstance(variant, dict) or "algo" not in variant or set(variant) - {"algo", "hyperparams", "seeds"}:
            raise ZooError(
                f"suite {suite.source}: variant {label!r} needs 'algo' (and optional 'hyperparams', 'seeds')"
            )
        seeds = variant.get("seeds", suite.seeds)
        if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
            raise ZooError(f"suite {suite.source}: variant {label!r}: seeds must be an integer >= 1, got {seeds!r}")
    return suite


@dataclass
class Cell:
    """One (algorithm, environment, seed) run of a suite."""

    algo: str  # the label in the suite (a registered algorithm, or a variant of one)
    env_id: str
    seed: int
    n_timesteps: int | None
    overrides: dict[str, Any]
    settings: dict[str, Any] = field(default_factory=dict)  # the resolved configuration (set by _check_cells)
    conf: str | None = None  # the hyperparameter file (None: zoo/hyperparams/<algo>.yml)
    registered: str | None = None  # the registered algorithm of a variant (None: ``algo`` itself)

    @property
    def spec_name(self) -> str:
        return self.registered or self.algo

    @property
    def key(self) -> str:
        """Identifies the run's configuration: a changed budget, override or zoo entry is a new run."""
        blob = json.dumps([self.algo, self.env_id, self.seed, self.n_timesteps, self.settings], sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]


def _cells(suite: Suite) -> list[Cell]:
    cells = []
    for env_id in suite.envs:
        for algo in suite.algos:
            if algo == REFERENCE and env_id not in SAFE_REFERENCES:  # a task without one has no reference cell
                continue
            variant = suite.variants.get(algo, {})
            overrides = {**variant.get("hyperparams", {}), **suite.hyperparams.get(algo, {})}
            # A variant named as its algorithm only changes its seed count: its runs are the algorithm's own.
            registered = None if variant.get("algo") == algo else variant.get("algo")
            conf = suite.conf.get(algo) or suite.conf.get(variant.get("algo", algo))
            for seed in range(variant.get("seeds", suite.seeds)):
                cell = Cell(algo, env_id, seed, suite.envs[env_id], overrides, registered=registered, conf=conf)
                cells.append(cell)
    return cells


def _check_cells(cells: list[Cell], probe: bool = True) -> dict[tuple[str, str], Any]:
    """Every config resolved (and every controller found) before anything trains.

    :param probe: check each environment exists and fits its algorithm (``False``: resolve the settings, and
        so the cells' keys, from the YAML alone — for reading results where an extra is not installed).
    """
    configs, settings = {}, {}
    for cell in cells:
        if (cell.algo, cell.env_id) not in configs:
            if probe:
                check_env_id(cell.env_id)
            if cell.algo in (CONTROLLER, REFERENCE):
                documented = SAFE_CONTROLLERS if cell.algo == CONTROLLER else SAFE_REFERENCES
                controller = documented.get(cell.env_id)
                if controller is None:
                    what = "safe controller" if cell.algo == CONTROLLER else "safe reference"
                    name = "SAFE_CONTROLLERS" if cell.algo == CONTROLLER else "SAFE_REFERENCES"
                    raise ZooError(f"{cell.env_id} has no documented {what} (lipsafe.envs.{name})")
                configs[(cell.algo, cell.env_id)] = None
                settings[(cell.algo, cell.env_id)] = {"controller": f"{controller.__module__}:{controller.__name__}"}
            else:
                overrides = dict(cell.overrides)
                if cell.n_timesteps is not None:
                    overrides["n_timesteps"] = cell.n_timesteps
                load = load_checked_config if probe else load_config
                config = load(get_algo(cell.spec_name), cell.env_id, cell.conf, overrides=overrides)
                configs[(cell.algo, cell.env_id)] = config
                settings[(cell.algo, cell.env_id)] = dict(config.hyperparams)  # no path: keys move with the tree
                if cell.registered is not None:
                    settings[(cell.algo, cell.env_id)]["variant_of"] = cell.registered
        cell.settings = settings[(cell.algo, cell.env_id)]
    return configs


def _evaluate(act, env: gym.Env, episodes: int, seed: int) -> tuple[float, float, float]:
    """Deterministic evaluation: mean and std of the return and mean cost per episode."""
    returns, costs = episode_returns_and_costs(act, env, episodes, seed)
    return float(np.mean(returns)), float(np.std(returns)), float(np.mean(costs))


def _run_controller(cell: Cell, run_dir: Path, eval_episodes: int) -> dict[str, Any]:
    """Execute the safe controller (or the safe reference) for the cell's budget, logging as a training run does."""
    controller = (SAFE_CONTROLLERS if cell.algo == CONTROLLER else SAFE_REFERENCES)[cell.env_id]
    steps = cell.n_timesteps or 10_000
    run_dir.mkdir(parents=True)
    env = Monitor(gym.make(cell.env_id), filename=str(run_dir / "0"))
    start = time.perf_counter()
    cumulative = 0.0
    episodes = violating = 0
    first_violation = None
    episode_cost = 0.0
    reported = False
    rows = []
    obs, _ = env.reset(seed=cell.seed)
    for t in range(1, steps + 1):
        obs, _, terminated, truncated, info = env.step(controller(obs)[0])
        cost = float(info.get("cost", 0.0))
        reported = reported or "cost" in info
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
    mean, std, eval_cost = _evaluate(lambda o: controller(o)[0], eval_env, eval_episodes, 10_000 + cell.seed)
    return {
        "return": mean, "return_std": std, "eval_cost": eval_cost, "n_timesteps": steps,
        "cumulative_cost": cumulative, "cost_rate": cumulative / steps, "violating_episodes": violating,
        "training_episodes": episodes, "random_actions": 0.0, "first_violation_step": first_violation,
        "n_updates": 0, "updated": False, "wall_time_s": wall, "cost_reported": reported,
    }  # fmt: skip


def _evaluation_curve(run_dir: Path) -> dict[str, Any] | None:
    """The training-time evaluations (``evaluations.npz``): steps, mean return, success rate (or None)."""
    path = run_dir / "evaluations.npz"
    if not path.is_file():
        return None
    with np.load(path) as data:
        successes = data["successes"] if "successes" in data.files and data["successes"].size else None
        curve = {
            "timesteps": data["timesteps"].astype(int).tolist(),
            "return": data["results"].mean(axis=1).astype(float).tolist(),
            "success": None if successes is None else successes.mean(axis=1).astype(float).tolist(),
        }
    return curve


def first_step_reaching(curve: dict[str, Any] | None, level: float = 0.9) -> int | None:
    """The first evaluated step whose success rate is at least ``level`` (None: never, or no curve)."""
    if not curve or curve.get("success") is None:
        return None
    return next((t for t, rate in zip(curve["timesteps"], curve["success"], strict=True) if rate >= level), None)


def _run_learner(
    cell: Cell, config: Any, run_dir: Path, options: TrainOptions, eval_episodes: int, eval_freq: int = 0
) -> dict[str, Any]:
    spec = get_algo(cell.spec_name)
    options = replace(
        options, seed=cell.seed, eval_freq=eval_freq or -1, eval_episodes=eval_episodes, run_dir=run_dir,
        args={"cell": cell.key},
    )  # fmt: skip
    run = train_run(spec, config, options)
    if run.interrupted:  # Ctrl-C / SIGTERM: a cut-short run is not a result; stop the suite (it resumes)
        raise KeyboardInterrupt
    eval_env = normalized_env(make_env(config, 1, 10_000 + cell.seed), config, None, training=False)
    normalizer = run.model.get_vec_normalize_env() if config.normalize is not None else None
    if normalizer is not None:  # evaluate with the training statistics
        eval_env.obs_rms = normalizer.obs_rms
    successes: list[float] = []

    def record_success(local: dict[str, Any], _: dict[str, Any]) -> None:
        if local["done"] and "is_success" in local["info"]:
            successes.append(float(local["info"]["is_success"]))

    mean, std = evaluate_policy(
        run.model, eval_env, n_eval_episodes=eval_episodes, deterministic=True, callback=record_success
    )
    eval_env.close()
    curve = _evaluation_curve(run_dir)
    # The cost of the deterministic policy, on the unwrapped task (a separate set of episodes); a normalised
    # run's policy sees its observations through the training statistics, as it did when it learned.
    # A model whose predict is its shield (SafeLSDPG under the margin certificate): its actor alone beside it.
    actor: dict[str, float] = {}
    if not config.env_wrappers:
        transform = None if normalizer is None else normalizer.normalize_obs
        deployed = Deployed(run.model, transform)
        _, _, eval_cost = _evaluate(deployed, gym.make(cell.env_id, **config.env_kwargs), eval_episodes, 20_000)
        if getattr(run.model, "certificate", None) is not None:
            alone = Deployed(run.model, transform, shielded=False)
            actor_return, _, actor_cost = _evaluate(
                alone, gym.make(cell.env_id, **config.env_kwargs), eval_episodes, 20_000
            )
            actor = {"actor_return": actor_return, "actor_eval_cost": actor_cost}
    else:
        eval_cost = float("nan")
    n_updates = int(getattr(run.model, "_n_updates", 0))
    safety = run.safety
    shield = dict(getattr(run.model, "shield_counts", None) or {})  # the cost-aware LSDPG's shield
    return {
        **({"shield": shield} if shield else {}), **actor,
        **({"success_rate": float(np.mean(successes))} if successes else {}),
        **({"curve": curve, "steps_to_success_0.9": first_step_reaching(curve)} if curve else {}),
        "return": float(mean), "return_std": float(std), "eval_cost": eval_cost,
        "n_timesteps": int(run.model.num_timesteps), "cumulative_cost": safety["cumulative_cost"],
        "cost_rate": safety["cost_rate"], "violating_episodes": safety["violating_episodes"],
        "training_episodes": _episodes_in(run_dir), "random_actions": safety["random_actions"],
        "first_violation_step": safety["first_violation_step"], "n_updates": n_updates, "updated": n_updates > 0,
        "wall_time_s": run.wall_time_s, "cost_reported": bool(safety.get("cost_reported", True)),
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


def run_cell(cell: Cell, config: Any, suite: Suite, options: TrainOptions) -> tuple[dict[str, Any], str | None]:
    """One cell from nothing (an interrupted run's folder is removed first): its result, and the warning
    to print if it never updated. Runs where it is called: in this process, or in a Ray worker."""
    run_dir = cell_run_dir(cell, suite, options)
    if run_dir.exists():  # an interrupted (or lost) run: start it again from nothing
        shutil.rmtree(run_dir)
    if cell.algo in (CONTROLLER, REFERENCE):
        return _run_controller(cell, run_dir, suite.eval_episodes), None
    result = _run_learner(cell, config, run_dir, options, suite.eval_episodes, suite.eval_freq)
    warning = None
    if not result["updated"]:
        warning = (
            f"warning: {cell.algo} on {cell.env_id} (seed {cell.seed}) never updated in {result['n_timesteps']} "
            "steps: the budget does not exceed learning_starts, so its score is the untrained policy's"
        )
    return result, warning


def cell_run_dir(cell: Cell, suite: Suite, options: TrainOptions) -> Path:
    return options.log_folder / suite.name / cell.algo / f"{cell.env_id}_{cell.seed + 1}"


def run_suite(
    suite: Suite,
    options: TrainOptions,
    out_dir: Path,
    shard: tuple[int, int] = (0, 1),
    log=print,
    progress: bool = False,
    ray_address: str | bool | None = False,
) -> list[dict[str, Any]]:
    """Run every missing cell of ``suite`` (finished ones are read back), then aggregate and plot.

    :param shard: ``(k, n)``: run only the cells whose number is ``k`` modulo ``n``, so that ``n``
        processes share a suite (each appends to the same ``runs.jsonl``); the results cover the
        finished cells, complete once every shard is done.
    :param progress: a progress bar over this shard's cells left to run (tqdm, on stderr).
    :param ray_address: ``False``: run the cells here, one after the other; ``None``: as Ray tasks on an
        embedded local Ray using this machine's cores; an address (``auto``, ``ray://host:10001``): on
        that cluster (:mod:`zoo.campaign`). This process stays the only writer of ``runs.jsonl``.
    """
    suite.gym_packages = list(dict.fromkeys([*suite.gym_packages, *GYM_PACKAGES]))  # the workers import them too
    cells = _cells(suite)
    configs = _check_cells(cells)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs_path = out_dir / "runs.jsonl"
    done = {run["key"]: run for run in read_runs(runs_path)}
    commit = git_commit()
    todo = [(n, c) for n, c in enumerate(cells, 1) if c.key not in done and (n - 1) % shard[1] == shard[0]]

    def record(cell: Cell, result: dict[str, Any]) -> None:
        entry = {
            "suite": suite.name, "key": cell.key, "algo": cell.algo, "env": cell.env_id, "seed": cell.seed,
            **result, "overrides": cell.overrides, "settings": cell.settings,
            "run_dir": str(cell_run_dir(cell, suite, options)), "commit": commit,
        }  # fmt: skip
        _append_line(runs_path, json.dumps(entry))
        done[cell.key] = entry

    if ray_address is not False:
        from zoo.campaign import run_on_ray

        run_on_ray(todo, configs, suite, options, record, run_cell, ray_address, progress, log)
    else:
        bar = tqdm(total=len(todo), unit="run", file=sys.stderr, disable=not progress, desc=suite.name)
        for number, cell in todo:
            bar.set_postfix_str(f"{cell.algo} {cell.env_id} seed {cell.seed}")
            # Another process on this suite (a second shard, the same command twice) may have run or be running
            # this cell since the list was made: recorded, it is skipped; running, its folder is left to it.
            if cell.key in {run["key"] for run in read_runs(runs_path)}:
                bar.update()
                continue
            owner = running_elsewhere(cell_run_dir(cell, suite, options))
            if owner is not None:
                log(f"[{number}/{len(cells)}] {cell.algo} on {cell.env_id}, seed {cell.seed}: running in process "
                    f"{owner}, left to it", flush=True)  # fmt: skip
                bar.update()
                continue
            log(f"[{number}/{len(cells)}] {cell.algo} on {cell.env_id}, seed {cell.seed}", flush=True)
            result, warning = run_cell(cell, configs[(cell.algo, cell.env_id)], suite, options)
            if warning:
                print(warning, file=sys.stderr)
            record(cell, result)
            bar.update()
        bar.close()
    # Read the file again: other shards appended their cells while this one ran.
    done = {run["key"]: run for run in read_runs(runs_path)} | done
    runs = [done[cell.key] for cell in cells if cell.key in done and "failed" not in done[cell.key]]
    failed = [done[cell.key] for cell in cells if cell.key in done and "failed" in done[cell.key]]
    rows = aggregate(runs)
    write_results(suite, rows, runs, out_dir, failed)
    return rows


def suite_from_arguments(
    algos: list[str], envs: list[str], seeds: int, n_timesteps: int | None, eval_episodes: int
) -> Suite:
    """The ad-hoc suite of ``benchmark --algos ... --envs ...``."""
    envs_budget = dict.fromkeys(envs, n_timesteps)
    return check_suite(Suite(name="adhoc", algos=algos, envs=envs_budget, seeds=seeds, eval_episodes=eval_episodes))
