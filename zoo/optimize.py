"""Hyperparameter search with Optuna, on a study that any number of workers can share.

The study lives in an Optuna storage: by default an SQLite file under the log folder; any SQLAlchemy
URL (``postgresql://user:pass@host/db``) or a journal file (``journal:<path>``, for file systems
shared between machines) lets workers on many machines run ``optimize`` on the same
``--study-name`` at once. Each worker's sampler seed mixes ``--seed`` with its host and process
(:func:`worker_seed`), so that workers do not repeat each other's trials. On a database, running
trials send a heartbeat (``--heartbeat``): a killed worker's trial is marked failed after twice that
and retried once by the next worker. Optuna's journal storage has no heartbeat: there a worker starting
marks failed the RUNNING trials of workers *on its own host* whose process is gone
(:func:`fail_dead_local_trials`); a trial of a worker killed on another host stays RUNNING — use a
database (``postgresql://…``) when workers on several machines may die. Keys given with
``--hyperparams`` are fixed: a sampled value of the same key (``policy_kwargs`` key by key) is replaced
by the fixed one, and the trial's ``hyperparams`` attribute (what ``best_params.yml`` holds) says so.
Each trial trains ``--n-seeds`` models and its objective is the
mean of their final evaluations; intermediate evaluations feed the pruner.
"""

from __future__ import annotations

import os
import random
import socket
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import sqlalchemy
import yaml
from optuna.storages import JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend
from stable_baselines3.common.callbacks import EvalCallback

from lipsafe.common.runs import folderless_logger
from lipsafe.safety import SafetyMetricsCallback
from zoo.callbacks import atomic_write_text
from zoo.config import Config, build_config
from zoo.errors import ZooError
from zoo.experiment import build_model, make_env, normalized_env, probe_spaces
from zoo.registry import AlgoSpec


@dataclass
class OptimizeOptions:
    log_folder: Path = Path("logs")
    n_trials: int = 10
    storage: str | None = None
    study_name: str | None = None
    n_jobs: int = 1
    sampler: str = "tpe"
    pruner: str = "median"
    n_seeds: int = 1
    n_evaluations: int = 2
    eval_episodes: int = 5
    seed: int = 0
    device: str = "auto"
    heartbeat: float | None = 60.0
    fixed: dict[str, Any] | None = None  # --hyperparams: held under the search
    progress: bool = False  # Optuna's progress bar over this worker's trials
    entry_n_timesteps: int | None = None  # the entry's own budget: best_params.yml's (not the trials' -n)


class _HoldFixed:
    """An Optuna trial that does not sample what ``--hyperparams`` fixed: those names are answered with a
    placeholder (the first choice, the lower bound) that the fixed value then replaces, and never recorded,
    so that ``trials.csv`` and the best trial's parameters show only what was searched and used."""

    def __init__(self, trial: optuna.Trial, fixed: set[str]):
        self._trial, self._fixed = trial, fixed

    def suggest_categorical(self, name: str, choices: Any, *args: Any, **kwargs: Any) -> Any:
        held = name in self._fixed
        return choices[0] if held else self._trial.suggest_categorical(name, choices, *args, **kwargs)

    def suggest_float(self, name: str, low: float, high: float, *args: Any, **kwargs: Any) -> float:
        return low if name in self._fixed else self._trial.suggest_float(name, low, high, *args, **kwargs)

    def suggest_int(self, name: str, low: int, high: int, *args: Any, **kwargs: Any) -> int:
        return low if name in self._fixed else self._trial.suggest_int(name, low, high, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._trial, name)


def make_storage(url: str, heartbeat: float | None = None):
    """An Optuna storage from a URL: ``journal:<file>`` or any SQLAlchemy URL (SQLite waits for locks).
    With ``heartbeat`` seconds (databases only), a trial whose worker stopped beating for twice that is
    marked failed and retried once (Optuna's ``RetryFailedTrialCallback``)."""
    if url.startswith("journal:"):
        return JournalStorage(JournalFileBackend(url.removeprefix("journal:")))
    engine_kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {}
    beat = {}
    if heartbeat:
        beat = {
            "heartbeat_interval": int(max(heartbeat, 1)),
            "grace_period": int(max(2 * heartbeat, 2)),
            "failed_trial_callback": optuna.storages.RetryFailedTrialCallback(max_retry=1),
        }
    try:
        return RDBStorage(url, engine_kwargs=engine_kwargs, **beat)
    except Exception as error:  # bad URL, missing driver, unreachable server
        hint = ""
        if url.startswith("postgresql") and "import" in str(error).lower():
            hint = "; install the PostgreSQL driver: pip install -e '.[postgres]'"
        raise ZooError(f"--storage {url}: cannot open the Optuna storage ({error}){hint}") from error


def worker_seed(seed: int) -> int:
    """This worker's sampler seed: ``--seed`` mixed with the host name and process id, so that workers
    started with the same command on one study do not propose the same trials (with one seed, two
    random-sampler workers repeat each other's every trial, and TPE workers their start-up trials)."""
    return zlib.crc32(f"{seed}:{socket.gethostname()}:{os.getpid()}".encode())


def _sampler(name: str, seed: int):
    if name == "tpe":
        return optuna.samplers.TPESampler(n_startup_trials=5, seed=seed)
    return optuna.samplers.RandomSampler(seed=seed)


def _pruner(name: str, n_evaluations: int):
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=max(n_evaluations // 3, 1))
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=1, reduction_factor=4)
    return optuna.pruners.NopPruner()


def trial_hyperparams(
    spec: AlgoSpec, base: Config, trial: optuna.Trial, fixed: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The entry's hyperparameters with the trial's sampled values on top (``policy_kwargs`` merged), and
    the ``fixed`` ones (``--hyperparams``) on top of those."""
    fixed = dict(fixed or {})
    sampled = spec.sampler(_HoldFixed(trial, {*fixed, *(fixed.get("policy_kwargs") or {})}))
    merged = dict(base.hyperparams)
    policy_kwargs = {
        **(merged.get("policy_kwargs") or {}),
        **sampled.pop("policy_kwargs", {}),
        **(fixed.pop("policy_kwargs", None) or {}),
    }
    if policy_kwargs:
        merged["policy_kwargs"] = policy_kwargs
    if "noise_type" not in merged:  # no noise to tune (e.g. td3_nonoise)
        sampled.pop("noise_std", None)
    merged.update(sampled)
    merged.update(fixed)
    return merged


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_dead_local_trials(study: optuna.Study) -> int:
    """Mark FAILED the RUNNING trials started on this host by a process that is gone (journal storage has
    no heartbeat); return how many."""
    host, failed = socket.gethostname(), 0
    for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        worker = trial.user_attrs.get("worker") or {}
        if worker.get("host") == host and isinstance(worker.get("pid"), int) and not _alive(worker["pid"]):
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
            failed += 1
    return failed


class _TrialEvalCallback(EvalCallback):
    """Evaluations that report to the trial and stop training when the pruner says so."""

    def __init__(self, eval_env, trial: optuna.Trial, step_offset: int, **kwargs):
        super().__init__(eval_env, **kwargs)
        self.trial, self.step_offset, self.pruned = trial, step_offset, False
        self.n_reports = 0

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            super()._on_step()
            self.n_reports += 1
            self.trial.report(self.last_mean_reward, self.step_offset + self.n_reports)
            if self.trial.should_prune():
                self.pruned = True
                return False
        return True


def optimize(spec: AlgoSpec, base: Config, options: OptimizeOptions) -> optuna.Study:
    if spec.sampler is None:
        raise ZooError(f"{spec.name} has no search space (AlgoSpec.sampler)")
    probe_spaces(spec, base)
    root = options.log_folder / spec.name
    root.mkdir(parents=True, exist_ok=True)
    url = options.storage or f"sqlite:///{(root / 'optuna.db').resolve()}"
    study_name = options.study_name or f"{spec.name}_{base.env_id}"
    existing = _existing_trials(url, study_name)
    sampler_seed = worker_seed(options.seed)
    if existing is None:
        print(f"new study {study_name!r} in {url}; sampler seed {sampler_seed}", flush=True)
    else:  # rl-zoo's behaviour (load_if_exists), said out loud: a name reused by accident is visible
        print(
            f"continuing study {study_name!r} in {url} ({existing} trials so far; --study-name for a new one); "
            f"sampler seed {sampler_seed}",
            flush=True,
        )
    for attempt in range(5):
        # Workers that start together race to create the tables and the study: the loser retries.
        try:
            study = optuna.create_study(
                storage=make_storage(url, options.heartbeat),
                study_name=study_name,
                sampler=_sampler(options.sampler, sampler_seed),
                pruner=_pruner(options.pruner, options.n_evaluations),
                direction="maximize",
                load_if_exists=True,  # the other workers' study
            )
            break
        except (optuna.exceptions.DuplicatedStudyError, sqlalchemy.exc.OperationalError, ZooError):
            if attempt == 4:
                raise
            time.sleep(0.5 + random.random())

    if url.startswith("journal:"):
        dead = fail_dead_local_trials(study)
        if dead:
            print(f"marked {dead} trial(s) of dead workers on this host failed", flush=True)

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr("worker", {"host": socket.gethostname(), "pid": os.getpid()})
        hyperparams = trial_hyperparams(spec, base, trial, options.fixed)
        config = build_config(spec, base.env_id, f"{base.source} + trial {trial.number}", hyperparams)
        scores, costs = [], []
        eval_freq = max(config.n_timesteps // (options.n_evaluations * config.n_envs), 1)
        for k in range(options.n_seeds):
            seed = options.seed + 1000 * trial.number + k
            env = normalized_env(make_env(config, config.n_envs, seed), config, None, training=True)
            eval_env = normalized_env(make_env(config, 1, seed + 10_000), config, None, training=False)
            model = build_model(spec, config, env, seed, tensorboard_log=None, device=options.device, verbose=0)
            model.set_logger(folderless_logger(0))  # SB3 would make a SB3-<date> temporary folder per trial
            callback = _TrialEvalCallback(
                eval_env, trial, k * options.n_evaluations, n_eval_episodes=options.eval_episodes,
                eval_freq=eval_freq, deterministic=True, verbose=0,
            )
            safety = SafetyMetricsCallback(csv_path=False)
            model.learn(config.n_timesteps, callback=[safety, callback])
            costs.append(float(safety.summary()["cumulative_cost"]))
            env.close()
            eval_env.close()
            if callback.pruned:
                raise optuna.TrialPruned()
            scores.append(callback.last_mean_reward)
        trial.set_user_attr("seed_scores", [float(s) for s in scores])
        trial.set_user_attr("training_cost", costs)  # info["cost"] summed over each seed's training steps
        trial.set_user_attr("hyperparams", hyperparams)  # the full entry: best_params.yml is a --conf file
        return float(np.mean(scores))

    study.optimize(objective, n_trials=options.n_trials, n_jobs=options.n_jobs, show_progress_bar=options.progress)
    folder = report_folder(options.log_folder, spec, base.env_id, study_name)
    _write_report(study, folder, spec.name, base.env_id, options.entry_n_timesteps)
    return study


def report_folder(log_folder: Path, spec: AlgoSpec, env_id: str, study_name: str) -> Path:
    """Where ``optimize`` writes ``trials.csv`` and ``best_params.yml``."""
    return Path(log_folder) / spec.name / f"optimize_{env_id}_{study_name}"


def _existing_trials(url: str, study_name: str) -> int | None:
    """How many trials the study already has, or ``None`` when there is no such study yet."""
    try:
        summaries = optuna.get_all_study_summaries(make_storage(url), include_best_trial=False)
    except (ZooError, sqlalchemy.exc.OperationalError):  # not created yet, or a race with another worker
        return None
    return next((summary.n_trials for summary in summaries if summary.study_name == study_name), None)


def _write_report(
    study: optuna.Study, folder: Path, algo: str, env_id: str, entry_n_timesteps: int | None = None
) -> None:
    """``trials.csv`` (every trial so far, all workers) and ``best_params.yml``: the best trial's full
    entry as a hyperparameter file, so that ``train --conf best_params.yml`` trains it."""
    folder.mkdir(parents=True, exist_ok=True)
    trials = study.get_trials(deepcopy=False)
    keys = sorted({k for t in trials for k in t.params})
    lines = [",".join(["number", "state", "value", "training_cost", *keys])]
    for t in trials:
        values = [str(t.params.get(k, "")) for k in keys]
        cost = t.user_attrs.get("training_cost")
        cost = "" if cost is None else f"{sum(cost):.6g}"
        value = "" if t.value is None else f"{t.value:.6g}"
        lines.append(",".join([str(t.number), t.state.name, value, cost, *values]))
    atomic_write_text(folder / "trials.csv", "\n".join(lines) + "\n")
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    if complete:
        best = max(complete, key=lambda t: t.value)
        path = folder / "best_params.yml"
        header = (
            f"# Best trial {best.number} of study {study.study_name!r}: objective {best.value:.6g}; "
            f"sampled {best.params}.\n# Train it: lipsafe-zoo train --algo {algo} --env {env_id} --conf {path}\n"
        )
        hyperparams = dict(best.user_attrs.get("hyperparams", best.params))
        if entry_n_timesteps is not None:  # the entry's budget: the trials' short one (-n) is for the search
            hyperparams["n_timesteps"] = entry_n_timesteps
        entry = {env_id: hyperparams}
        atomic_write_text(path, header + yaml.safe_dump(entry, sort_keys=True))
