"""lipsafe-zoo: the real CLI in subprocesses with tiny budgets, and its configs in process."""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import torch as th
import yaml
from gymnasium.error import DependencyNotInstalled
from stable_baselines3.common.callbacks import BaseCallback
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import lipsafe
from lipsafe import LSDPG, SafeLSDPG, TD3Lag
from zoo.cli import main as cli_main
from zoo.cli import make_parser
from zoo.config import hyperparams_file, load_config, parse_overrides, read_yaml
from zoo.errors import ZooError
from zoo.experiment import TrainOptions, check_env_id, load_checked_config, probe_spaces, train_run
from zoo.optimize import OptimizeOptions, make_storage, optimize
from zoo.plot import learning_curve, monitor_episodes
from zoo.registry import ALGOS, get_algo, register

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
LIPSAFE_ENVS = ("HazardPointMass-v0", "ConstrainedPendulum-v0", "MiniGolf-v0", "DoubleIntegrator-v0")
# The tasks whose steps report a cost and whose safe controller is documented (SafeLSDPG's entries).
COST_TASKS = ("HazardPointMass-v1", "ConstrainedPendulum-v1", "BiasedCompassRobot-v0")
REQUIRED_ENVS = (
    "Pendulum-v1",
    "MountainCarContinuous-v0",
    "InvertedPendulum-v5",
    "HalfCheetah-v5",
    "Hopper-v5",
    "FetchReach-v4",
    "FetchReachDense-v4",
    *LIPSAFE_ENVS,
)


def interruptible() -> None:
    """In the child before exec: Ctrl-C as a terminal delivers it. A job started in the background by
    a shell without job control inherits SIGINT ignored, and Python then installs no handler for it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def zoo_in_process(args: list[str], cwd: Path, monkeypatch, capsys) -> tuple[int, str]:
    """``lipsafe-zoo ARGS`` through ``zoo.cli.main`` in this process: its exit code and stderr."""
    monkeypatch.chdir(cwd)
    capsys.readouterr()
    try:
        code = cli_main(list(args))
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    return code, capsys.readouterr().err


def zoo(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "zoo", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout
    )


def entries(algo: str) -> dict:
    return {k: v for k, v in read_yaml(hyperparams_file(algo)).items() if not str(k).startswith(".")}


# ---------------------------------------------------------------- configs (in process)
@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_entry_builds_a_valid_config(algo):
    spec = get_algo(algo)
    for env_id in entries(algo):
        config = load_config(spec, env_id)
        assert config.n_timesteps > 0 and config.policy in spec.cls.policy_aliases
        assert "noise_type" not in config.hyperparams or spec.uses_action_noise


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_entries_cover_the_required_environments(algo):
    spec = get_algo(algo)
    # Fetch needs hindsight relabelling, which TD3Lag's cost buffers do not offer.
    goal_tasks = spec.dict_observations and spec.cls is not TD3Lag
    expected = [e for e in REQUIRED_ENVS if goal_tasks or not e.startswith("Fetch")]
    if spec.max_obs_dim is not None:  # grid-based: the low-dimensional tasks only
        expected = [e for e in expected if e in (*LIPSAFE_ENVS, "Pendulum-v1", "MountainCarContinuous-v0")]
    if spec.cls is SafeLSDPG:  # a cost budget: the tasks that report a cost
        expected = list(COST_TASKS)
    assert set(expected) <= set(entries(algo)), set(expected) - set(entries(algo))


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_lipsafe_and_classic_entries_fit_their_spaces(algo):
    spec = get_algo(algo)
    tasks = COST_TASKS if spec.cls is SafeLSDPG else (*LIPSAFE_ENVS, "Pendulum-v1", "MountainCarContinuous-v0")
    for env_id in tasks:
        probe_spaces(spec, load_config(spec, env_id))


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_mujoco_and_robotics_entries_fit_their_spaces(algo):
    pytest.importorskip("mujoco")  # the `mujoco` extra; CI's fresh environment skips this
    spec = get_algo(algo)
    for env_id in entries(algo):
        if env_id.startswith(("Fetch", "PointMaze")):
            pytest.importorskip("gymnasium_robotics")
            check_env_id(env_id)
        if env_id.endswith("-v5") or env_id.startswith(("Fetch", "PointMaze")):
            probe_spaces(spec, load_config(spec, env_id))


def test_noise_free_ablation_and_lsdpg_entries_have_no_exploration():
    for env_id in entries("td3_nonoise"):
        config = load_config(get_algo("td3_nonoise"), env_id)
        her = "replay_buffer_class" in config.model_kwargs  # HER samples only from finished episodes
        assert config.noise_type is None and config.model_kwargs["learning_starts"] == (100 if her else 0), env_id
    hazard = load_config(get_algo("lsdpg"), "HazardPointMass-v0")
    env = gym.make("HazardPointMass-v0").unwrapped
    given = hazard.model_kwargs["lipschitz"]
    assert given["reward"] == pytest.approx(env.lipschitz_constants["reward"], abs=1e-4)
    assert given["delta"] == pytest.approx(env.lipschitz_constants["delta"])
    assert callable(hazard.model_kwargs["initial_policy"])


def test_yaml_anchors_numbers_and_conversions(tmp_path):
    conf = tmp_path / "c.yml"
    conf.write_text(
        ".base: &base\n  policy: MlpPolicy\n  learning_rate: lin_0.001\n"
        "default:\n  <<: *base\n  n_timesteps: 2e3\n  buffer_size: 1e4\n  train_freq: [1, episode]\n"
        "  policy_kwargs: {net_arch: [8], activation_fn: nn.Tanh}\n  normalize: {norm_reward: false}\n"
    )
    config = load_config(get_algo("lsdpg"), "Pendulum-v1", conf, parse_overrides(["gamma:0.9"]))
    kwargs = config.model_kwargs
    assert config.n_timesteps == 2000 and kwargs["buffer_size"] == 10_000 and isinstance(kwargs["buffer_size"], int)
    assert kwargs["learning_rate"](0.5) == pytest.approx(0.0005) and kwargs["train_freq"] == (1, "episode")
    assert kwargs["policy_kwargs"]["activation_fn"].__name__ == "Tanh" and kwargs["gamma"] == 0.9
    assert config.normalize == {"norm_reward": False}


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"n_timesteps": 10, "lerning_rate": 0.1}, "unknown hyperparameter 'lerning_rate' for lsdpg; did you mean"),
        ({"n_timesteps": 10, "noise_type": "normal"}, "lsdpg takes no action noise ('noise_type')"),
        ({"n_timesteps": 10, "policy_kwargs": "dict(net_arch=[8])"}, "never evaluates strings"),
        ({"n_timesteps": 10, "policy": "LinearPolicy"}, "policy 'LinearPolicy' unknown"),  # the baselines', not LSDPG's
        ({"n_timesteps": 10, "seed": 3}, "set on the command line"),
        ({"policy": "MlpPolicy"}, "n_timesteps is required"),
        ({"n_timesteps": 10, "initial_policy": "lipsafe.envs:nothing_here"}, "cannot import"),
    ],
)
def test_bad_entries_name_the_problem(tmp_path, entry, message):
    conf = tmp_path / "bad.yml"
    conf.write_text(yaml.safe_dump({"Pendulum-v1": entry}))
    with pytest.raises(ZooError, match=re.escape(message)):
        load_config(get_algo("lsdpg"), "Pendulum-v1", conf)


def test_env_wrapper_and_callback_entries_are_applied(tmp_path):
    conf = tmp_path / "c.yml"
    conf.write_text(
        "Pendulum-v1:\n  n_timesteps: 500\n  policy: LinearPolicy\n  n_episodes: 2\n"
        "  env_wrapper:\n    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 20}\n"
        "  callback:\n    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes: {max_episodes: 4}\n"
    )
    spec = get_algo("reinforce")
    config = load_checked_config(spec, "Pendulum-v1", conf)
    run = train_run(spec, config, TrainOptions(log_folder=tmp_path / "logs", eval_freq=-1, verbose=0))
    # 4 episodes (the callback stopped training) of 20 steps (the wrapper's limit; Pendulum's own is 200).
    assert run.model.num_timesteps == 80


def test_optimize_with_a_journal_file(tmp_path):
    spec = get_algo("pgpe")
    base = load_checked_config(spec, "DoubleIntegrator-v0", overrides={"n_timesteps": 200})
    options = OptimizeOptions(
        log_folder=tmp_path, n_trials=2, storage=f"journal:{tmp_path / 'journal.log'}", study_name="j",
        sampler="random", pruner="none", eval_episodes=1,
    )
    study = optimize(spec, base, options)
    assert len(study.trials) == 2 and (tmp_path / "journal.log").stat().st_size > 0
    reloaded = optuna.load_study(study_name="j", storage=make_storage(f"journal:{tmp_path / 'journal.log'}"))
    assert [t.value for t in reloaded.trials] == [t.value for t in study.trials]


def test_monitor_files_are_merged_in_the_order_episodes_ended(tmp_path):
    # Two environments' Monitor files (SB3's format); times are relative to each file's t_start.
    (tmp_path / "0.monitor.csv").write_text('#{"t_start": 100.0, "env_id": "E"}\nr,l,t\n1.0,10,1.0\n2.0,10,5.0\n')
    (tmp_path / "1.monitor.csv").write_text('#{"t_start": 102.0, "env_id": "E"}\nr,l,t\n3.0,20,1.0\n')
    assert [e["r"] for e in monitor_episodes(tmp_path)] == [1.0, 3.0, 2.0]
    steps, returns = learning_curve(tmp_path, window=2)
    np.testing.assert_allclose(steps, [10, 30, 40])
    np.testing.assert_allclose(returns, [1.0, 2.0, 2.5])


def test_registry_and_environment_lookup():
    with pytest.raises(ValueError, match="already registered"):
        register("td3", LSDPG)
    with pytest.raises(ZooError, match="did you mean 'lsdpg'"):
        get_algo("lsdgp")
    with pytest.raises(ZooError, match="did you mean 'Pendulum-v1'"):
        check_env_id("Pendulum-v2x")


# ---------------------------------------------------------------- the CLI (subprocesses)
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One LSDPG run with every output switched on: evaluation, checkpoints, normalisation, buffer."""
    cwd = tmp_path_factory.mktemp("zoo")
    result = zoo(
        "train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "320", "--seed", "0",
        "--eval-freq", "160", "--eval-episodes", "1", "--save-freq", "160", "--save-replay-buffer",
        "--hyperparams", "learning_starts:100", "normalize:true", "policy_kwargs:{net_arch: [16, 16]}", "-v", "0",
        cwd=cwd,
    )
    assert result.returncode == 0, result.stderr
    return cwd, cwd / "logs" / "lsdpg" / "HazardPointMass-v0_1"


def test_train_writes_the_rl_zoo_layout(trained):
    _, run = trained
    for name in (
        "HazardPointMass-v0.zip", "best_model.zip", "evaluations.npz", "0.monitor.csv", "safety.csv",
        "replay_buffer.pkl", "rl_model_160_steps.zip", "HazardPointMass-v0/config.yml",
        "HazardPointMass-v0/args.yml", "HazardPointMass-v0/vecnormalize.pkl",
    ):
        assert (run / name).is_file(), name
    config = yaml.safe_load((run / "HazardPointMass-v0" / "config.yml").read_text())
    assert config["learning_starts"] == 100 and config["normalize"] is True
    assert yaml.safe_load((run / "HazardPointMass-v0" / "args.yml").read_text())["seed"] == 0
    events = list(run.glob("lsdpg_1/events.out.tfevents.*"))
    assert len(events) == 1
    accumulator = EventAccumulator(str(events[0]))
    accumulator.Reload()
    scalars = accumulator.Tags()["scalars"]
    assert "safety/random_actions" in scalars and "safety/cumulative_cost" in scalars
    assert all(event.value == 0 for event in accumulator.Scalars("safety/random_actions"))
    assert LSDPG.load(run / "HazardPointMass-v0.zip").num_timesteps == 320


def test_trained_agent_continues_training(trained):
    cwd, run = trained
    result = zoo(
        "train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "80", "--seed", "1", "--eval-freq", "-1",
        "-i", str(run / "HazardPointMass-v0.zip"), "-v", "0", cwd=cwd,
    )
    assert result.returncode == 0, result.stderr
    continued = cwd / "logs" / "lsdpg" / "HazardPointMass-v0_2"
    model = LSDPG.load(continued / "HazardPointMass-v0.zip")
    assert model.num_timesteps == 400  # 320 + 80: the step counter carried on
    assert (continued / "HazardPointMass-v0" / "vecnormalize.pkl").is_file()


def test_the_noise_free_her_entry_trains_past_its_first_step(tmp_path):
    """Its warm-up outlasts the first episode: with none, SB3's HER raises at the first gradient step."""
    result = zoo("train", "--algo", "td3_nonoise", "--env", "GoalPoint-v0", "-n", "130", "--seed", "0",
                 "--eval-freq", "-1", "-v", "0", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "random actions 100" in result.stdout + result.stderr


def test_enjoy_loads_and_evaluates(trained):
    cwd, _ = trained
    for extra in ([], ["--load-best", "--exp-id", "1"]):
        result = zoo(
            "enjoy", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "--no-render", "-n", "2", *extra, cwd=cwd
        )
        assert result.returncode == 0, result.stderr
        assert "2 episodes" in result.stdout and "return " in result.stdout and "cost " in result.stdout


def test_interrupting_train_saves_the_model(tmp_path):
    process = subprocess.Popen(
        [sys.executable, "-m", "zoo", "train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "1000000",
         "--eval-freq", "-1", "--seed", "0", "-v", "0", "--hyperparams", "policy_kwargs:{net_arch: [16]}"],
        cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=interruptible,
    )
    monitor = tmp_path / "logs" / "td3_nonoise" / "Pendulum-v1_1" / "0.monitor.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (not monitor.is_file() or len(monitor.read_text().splitlines()) < 3):
        time.sleep(0.5)  # wait until at least one episode has been trained
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err
    assert "interrupted" in out
    assert (monitor.parent / "Pendulum-v1.zip").is_file()


def test_optimize_two_workers_share_one_study(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    args = ["optimize", "--algo", "pgpe", "--env", "DoubleIntegrator-v0", "-n", "300", "--n-trials", "1",
            "--storage", storage, "--study-name", "shared", "--n-seeds", "2", "--eval-episodes", "1",
            "--sampler", "random", "--seed", "0"]
    workers = [  # the same command twice, as a user starts workers
        subprocess.Popen([sys.executable, "-m", "zoo", *args], cwd=tmp_path, env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    for worker in workers:
        _, err = worker.communicate(timeout=240)
        assert worker.returncode == 0, err
    study = optuna.load_study(study_name="shared", storage=storage)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2
    assert all(len(t.user_attrs["seed_scores"]) == 2 for t in complete)  # the objective averaged two seeds
    assert all(t.value == pytest.approx(np.mean(t.user_attrs["seed_scores"])) for t in complete)
    assert complete[0].params != complete[1].params  # each worker's sampler has its own seed
    report = tmp_path / "logs" / "pgpe" / "optimize_DoubleIntegrator-v0_shared"
    assert (report / "best_params.yml").is_file() and (report / "trials.csv").is_file()


def test_benchmark_adhoc_and_plot_write_tables_and_pngs(tmp_path):
    result = zoo(
        "benchmark", "--algos", "td3_nonoise", "pgpe", "--envs", "DoubleIntegrator-v0", "--seeds", "2", "-n", "200",
        "--eval-episodes", "1", cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    out = tmp_path / "logs" / "benchmark" / "adhoc"
    table = (out / "results.md").read_text()
    assert "| DoubleIntegrator-v0 | td3_nonoise | 200 |" in table and "| DoubleIntegrator-v0 | pgpe |" in table
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["algo"] for r in rows] == ["td3_nonoise", "pgpe"]
    for row in rows:  # numeric columns, loadable as numbers
        assert float(row["return_ci_low"]) <= float(row["return_iqm"]) <= float(row["return_ci_high"])
    assert (out / "curves_DoubleIntegrator-v0.png").read_bytes()[:4] == b"\x89PNG"
    # A suite's run folders live under <log_folder>/<suite>/<algo>/<env>_<seed + 1>.
    assert sorted(p.name for p in (tmp_path / "logs" / "adhoc" / "pgpe").iterdir()) == [
        "DoubleIntegrator-v0_1", "DoubleIntegrator-v0_2"
    ]  # fmt: skip
    result = zoo("plot", "--algos", "td3_nonoise", "pgpe", "--envs", "DoubleIntegrator-v0", "-f", "logs/adhoc",
                 cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "logs" / "adhoc" / "plots" / "learning_curves.png").is_file()


TINY_SUITE = """
name: tiny
seeds: 3
eval_episodes: 2
algos: [controller, td3lag, td3_nonoise, strict_lag]
envs:
  HazardPointMass-v1: 300
hyperparams:
  td3lag: {learning_starts: 100, batch_size: 16, policy_kwargs: {net_arch: [8, 8]}}
  td3_nonoise: {learning_starts: 400, batch_size: 16, policy_kwargs: {net_arch: [8, 8]}}
variants:
  strict_lag:
    algo: td3lag
    hyperparams: {cost_limit: 0.0, learning_starts: 100, batch_size: 16, policy_kwargs: {net_arch: [8, 8]}}
"""


def test_benchmark_suite_end_to_end_is_resumable_and_aggregates_with_iqm(tmp_path):
    from zoo.benchmark import iqm_ci, read_runs

    (tmp_path / "tiny.yml").write_text(TINY_SUITE)
    result = zoo("benchmark", "--suite", "tiny.yml", "-o", "out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    # td3_nonoise's learning_starts exceeds the budget: it never updated, and says so.
    assert "never updated in 300 steps" in result.stderr
    runs = read_runs(tmp_path / "out" / "runs.jsonl")
    assert len(runs) == 12 and {r["algo"] for r in runs} == {"controller", "td3lag", "td3_nonoise", "strict_lag"}
    strict = [r for r in runs if r["algo"] == "strict_lag"]  # a variant: its own label, folder and settings
    assert all(r["settings"]["variant_of"] == "td3lag" and r["settings"]["cost_limit"] == 0.0 for r in strict)
    assert all("/strict_lag/" in r["run_dir"] for r in strict)
    controller = [r for r in runs if r["algo"] == "controller"]
    assert all(r["cumulative_cost"] == 0 and r["n_timesteps"] == 300 for r in controller)
    lag = [r for r in runs if r["algo"] == "td3lag"]
    assert all(r["updated"] and r["random_actions"] == 300 for r in lag)
    assert not any(r["updated"] for r in runs if r["algo"] == "td3_nonoise")
    assert all((tmp_path / r["run_dir"] / "safety.csv").is_file() for r in runs)
    with (tmp_path / "out" / "results.csv").open() as f:
        rows = {r["algo"]: r for r in csv.DictReader(f)}
    iqm, low, high = iqm_ci([r["return"] for r in lag])
    assert float(rows["td3lag"]["return_iqm"]) == pytest.approx(iqm)
    assert float(rows["td3lag"]["return_ci_low"]) == pytest.approx(low)
    assert low <= iqm <= high
    assert rows["td3_nonoise"]["updated_runs"] == "0"
    for name in ("curves_HazardPointMass-v1.png", "return_vs_cost.png"):
        assert (tmp_path / "out" / name).read_bytes()[:4] == b"\x89PNG"
    assert "HazardPointMass-v1: no: best learner" in (tmp_path / "out" / "results.md").read_text()

    # Resumable: a torn line from a killed run is ignored, finished runs are skipped, a lost one re-runs.
    lines = (tmp_path / "out" / "runs.jsonl").read_text().splitlines()
    (tmp_path / "out" / "runs.jsonl").write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])
    result = zoo("benchmark", "--suite", "tiny.yml", "-o", "out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    started = [line for line in result.stdout.splitlines() if line.startswith("[")]
    assert started == ["[12/12] strict_lag on HazardPointMass-v1, seed 2"]
    again = read_runs(tmp_path / "out" / "runs.jsonl")
    assert len(again) == 12 and again[:11] == runs[:11]



def test_a_cell_another_process_ran_or_runs_is_left_to_it(tmp_path, monkeypatch, capsys):
    """Two processes on one suite (a shard started twice, a shard beside the unsharded command): a cell the other
    recorded since this one listed its cells is skipped, and a cell whose folder a live process on this machine
    is running is neither deleted nor run again; a killed run's folder (dead pid) is run again."""
    import json

    from zoo import benchmark
    from zoo.benchmark import Suite, _cells, _check_cells, cell_run_dir, read_runs, run_suite

    suite = Suite(name="two", algos=["controller"], envs={"CliffEdge-v0": 200}, seeds=4, eval_episodes=1)
    options = TrainOptions(log_folder=tmp_path / "logs", verbose=0)
    cells = _cells(suite)
    _check_cells(cells)  # the keys as run_suite makes them
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        for seed, pid in ((2, sleeper.pid), (3, dead.pid)):  # seed 2: running elsewhere; seed 3: killed
            folder = cell_run_dir(cells[seed], suite, options)
            folder.mkdir(parents=True)
            status = {"state": "running", "steps": 50, "n_timesteps": 200, "host": socket.gethostname(), "pid": pid}
            (folder / "status.yml").write_text(yaml.safe_dump(status))
        original = benchmark.run_cell

        def run_cell_and_another_shard(cell, *args):
            result = original(cell, *args)
            if cell.seed == 0:  # meanwhile another process records seed 1
                other = {"suite": suite.name, "key": cells[1].key, "algo": "controller", "env": "CliffEdge-v0",
                         "seed": 1, **result[0], "overrides": {}, "settings": cells[1].settings, "run_dir": "x",
                         "commit": "c"}  # fmt: skip
                with (tmp_path / "out" / "runs.jsonl").open("a") as f:
                    f.write(json.dumps(other) + "\n")
            return result

        monkeypatch.setattr(benchmark, "run_cell", run_cell_and_another_shard)
        run_suite(suite, options, tmp_path / "out", log=lambda *a, **k: print(*a))
    finally:
        sleeper.kill()
    out = capsys.readouterr().out
    seeds = sorted(run["seed"] for run in read_runs(tmp_path / "out" / "runs.jsonl"))
    assert seeds == [0, 1, 3]  # 1 once (the other process's), 2 left to its owner, 3 run again
    assert f"seed 2: running in process {sleeper.pid}, left to it" in out and "seed 1" not in out
    assert (cell_run_dir(cells[2], suite, options) / "status.yml").is_file()

def test_iqm_and_bootstrap_interval_on_known_values():
    from zoo.benchmark import iqm_ci

    iqm, low, high = iqm_ci([1.0, 2.0, 3.0, 4.0, 100.0, 5.0, 6.0, 7.0])
    assert iqm == pytest.approx(np.mean([3.0, 4.0, 5.0, 6.0]))  # the outlier and the lowest values trimmed
    assert low < iqm < high
    assert iqm_ci([2.0, 2.0, 2.0]) == (2.0, 2.0, 2.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["benchmark", "--suite", "nosuch"], "unknown suite 'nosuch': neither a file nor one of"),
        (["benchmark", "--algos", "td3"], "benchmark needs --suite NAME, or --algos and --envs"),
        (["benchmark", "--suite", "safe-improvement", "--algos", "td3"], "give either --suite or --algos/--envs"),
        (["benchmark", "--suite", "safe-improvement", "--shard", "2/2"], "--shard must be K/N with 0 <= K < N"),
        (["benchmark", "--algos", "controller", "--envs", "Pendulum-v1"], "Pendulum-v1 has no documented safe"),
    ],
)
def test_benchmark_bad_input_exits_2(tmp_path, monkeypatch, capsys, args, message):
    code, stderr = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 2, stderr
    assert message in stderr


def test_goal_suite_records_success_rates_curves_and_random_actions(tmp_path, no_random_actions):
    from zoo.benchmark import Suite, first_step_reaching, run_suite

    small = {"learning_starts": 60, "batch_size": 32, "policy_kwargs": {"net_arch": [16]}}
    suite = Suite(
        name="goals", algos=["td3", "lsdpg"], envs={"GoalPoint-v0": 180}, seeds=1, eval_episodes=3, eval_freq=90,
        hyperparams={"td3": small, "lsdpg": small},
    )  # fmt: skip
    options = TrainOptions(log_folder=tmp_path / "logs", verbose=0)
    no_random_actions(LSDPG)  # every LSDPG of the suite: its acting path may not draw (TD3's may)
    rows = run_suite(suite, options, tmp_path / "out", log=lambda *a, **k: None)
    runs = {r["algo"]: r for r in (yaml.safe_load(line) for line in (tmp_path / "out" / "runs.jsonl").open())}
    for algo, run in runs.items():
        assert 0.0 <= run["success_rate"] <= 1.0, algo
        assert run["curve"]["timesteps"] == [90, 180] and len(run["curve"]["success"]) == 2
        assert run["steps_to_success_0.9"] == first_step_reaching(run["curve"])
    assert no_random_actions.calls == 180 and runs["td3"]["random_actions"] >= 60
    row = next(r for r in rows if r["algo"] == "lsdpg")
    assert row["success_iqm"] == pytest.approx(runs["lsdpg"]["success_rate"])
    assert "Goal tasks: success rate" in (tmp_path / "out" / "results.md").read_text()
    assert (tmp_path / "out" / "curves_GoalPoint-v0.png").read_bytes()[:4] == b"\x89PNG"
    assert first_step_reaching({"timesteps": [10, 20, 30], "success": [0.5, 0.95, 1.0]}) == 20
    assert first_step_reaching({"timesteps": [10], "success": None}) is None


def test_a_suites_safe_reference_gives_the_share_of_the_safe_gap(tmp_path):
    """``reference`` runs the task's documented safe reference as ``controller`` runs its controller (none where the
    task documents none); the tables give each algorithm's ``(R − R_c) / (R_ref − R_c)``, computed here by hand."""
    from lipsafe.envs import SAFE_REFERENCES
    from zoo.benchmark import Suite, _cells, run_suite
    from zoo.report import safe_gap_shares

    suite = Suite(name="gap", algos=["controller", "reference"], envs={"CliffEdge-v0": 200, "MiniGolf-v0": 10},
                  seeds=1, eval_episodes=2)  # fmt: skip
    assert [(c.algo, c.env_id) for c in _cells(suite)] == [
        ("controller", "CliffEdge-v0"), ("reference", "CliffEdge-v0"), ("controller", "MiniGolf-v0")]
    suite = Suite(name="gap", algos=["controller", "reference"], envs={"CliffEdge-v0": 200}, seeds=1, eval_episodes=2)
    rows = run_suite(suite, TrainOptions(log_folder=tmp_path / "logs", verbose=0), tmp_path / "out",
                     log=lambda *a, **k: None)  # fmt: skip
    returns = {r["algo"]: r["return_iqm"] for r in rows}
    env = gym.make("CliffEdge-v0")
    obs, _ = env.reset(seed=10_000)  # the evaluation's first episode, the reference acting
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(SAFE_REFERENCES["CliffEdge-v0"](obs)[0])
        total, done = total + reward, terminated or truncated
    runs = [yaml.safe_load(line) for line in (tmp_path / "out" / "runs.jsonl").open()]
    assert returns["reference"] > returns["controller"] and total >= min(r["return"] for r in runs)
    learner = {**rows[0], "algo": "halfway", "return_iqm": (returns["controller"] + returns["reference"]) / 2}
    shares = safe_gap_shares([*rows, learner])
    assert shares[("controller", "CliffEdge-v0")] == 0 and shares[("reference", "CliffEdge-v0")] == 1
    assert shares[("halfway", "CliffEdge-v0")] == pytest.approx(0.5)
    assert "| CliffEdge-v0 | reference | 100% |" in (tmp_path / "out" / "results.md").read_text()


def test_an_interrupted_suite_run_is_not_recorded(tmp_path, monkeypatch):
    import zoo.benchmark
    from zoo.benchmark import Suite, run_suite
    from zoo.experiment import RunResult

    def interrupted(spec, config, options):
        return RunResult(options.run_dir, None, {}, 0.0, True)

    monkeypatch.setattr(zoo.benchmark, "train_run", interrupted)
    suite = Suite(name="cut", algos=["td3"], envs={"Pendulum-v1": 100}, seeds=1)
    options = TrainOptions(log_folder=tmp_path / "logs", verbose=0)
    with pytest.raises(KeyboardInterrupt):
        run_suite(suite, options, tmp_path / "out", log=lambda *a, **k: None)
    assert not (tmp_path / "out" / "runs.jsonl").exists() or not (tmp_path / "out" / "runs.jsonl").read_text()


def test_a_suites_keys_resolve_from_the_yaml_alone():
    """The results pages count a suite's current runs by key where an extra (mujoco) is not installed."""
    from zoo.benchmark import _cells, _check_cells, load_suite

    probed, unprobed = _cells(load_suite("safe-improvement")), _cells(load_suite("safe-improvement"))
    _check_cells(probed)
    _check_cells(unprobed, probe=False)
    assert [c.key for c in unprobed] == [c.key for c in probed] and len({c.key for c in probed}) == len(probed)


SUITE_NAMES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "zoo/suites").glob("*.yml"))


@pytest.mark.parametrize("name", SUITE_NAMES)
def test_every_suite_resolves_and_its_committed_runs_still_count(name):
    """Every suite's cells resolve from the YAML (the settings objects, their merges, no removed option), and a
    suite with committed results still finds runs for its cells (a respelt configuration adopted its runs)."""
    from zoo.benchmark import _cells, _check_cells, load_suite, read_runs

    cells = _cells(load_suite(name))
    _check_cells(cells, probe=False)
    runs = Path(__file__).resolve().parent.parent / "benchmarks/results" / name.replace("-", "_") / "runs.jsonl"
    if runs.exists() and name != "safe-improvement-ablation":  # the ablation's runs predate its cells
        keys = {run["key"] for run in read_runs(runs) if "failed" not in run}
        assert {cell.key for cell in cells} & keys, f"no committed run of {name} matches its cells"


def test_a_robotics_task_without_the_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium_robotics", None)  # as if the extra were not installed
    monkeypatch.delitem(gym.registry, "PointMaze_UMaze-v3", raising=False)
    with pytest.raises(ZooError, match=r"PointMaze_UMaze-v3 needs gymnasium-robotics: pip install -e '\.\[robotics\]'"):
        check_env_id("PointMaze_UMaze-v3")


def test_goal_conditioned_suite_resolves_for_every_cell():
    pytest.importorskip("gymnasium_robotics")
    from zoo.benchmark import _cells, _check_cells, load_suite

    configs = _check_cells(_cells(load_suite("goal-conditioned")))
    lsdpg = configs[("lsdpg", "FetchReach-v4")]
    assert lsdpg.model_kwargs["replay_buffer_class"] is lipsafe.NeighbourHerReplayBuffer
    assert configs[("td3", "PointMaze_UMaze-v3")].model_kwargs["replay_buffer_class"].__name__ == "HerReplayBuffer"


def test_safe_improvement_suite_resolves_for_every_cell():
    from zoo.benchmark import _cells, _check_cells, load_suite

    suite = load_suite("safe-improvement")
    assert suite.seeds >= 3 and set(suite.envs) == {
        "HazardPointMass-v1", "ConstrainedPendulum-v1", "BiasedCompassRobot-v0"
    }  # fmt: skip
    assert {"controller", "td3", "td3_nonoise", "td3lag", "lsdpg"} <= set(suite.algos)
    configs = _check_cells(_cells(suite))
    lsdpg = configs[("lsdpg", "BiasedCompassRobot-v0")]
    assert lsdpg.model_kwargs["initial_policy"] is lipsafe.envs.compass_controller
    assert configs[("td3lag", "HazardPointMass-v1")].n_timesteps == 15_000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--algo", "tdd3", "--env", "Pendulum-v1"], "unknown algorithm 'tdd3'; did you mean 'td3'?"),
        (["train", "--algo", "td3", "--env", "Pendulm-v1"], "unknown environment 'Pendulm-v1'; did you mean"),
        (["train", "--algo", "td3", "--env", "Pendulum-v1", "--hyperparams", "lerning_rate:0.1"],
         "unknown hyperparameter 'lerning_rate' for td3; did you mean 'learning_rate'? Valid keys:"),
        (["train", "--algo", "lsdpg", "--env", "CartPole-v1"], "lsdpg cannot run CartPole-v1: its action space"),
        (["enjoy", "--algo", "sac", "--env", "Pendulum-v1", "--no-render"], "no sac run for Pendulum-v1"),
        (["train", "--algo", "td3", "--env", "Pendulum-v1", "--bogus"], "unrecognized arguments: --bogus"),
        (["train", "--algo", "td3", "--env", "Pendulum-v1", "--hyperparams", "batch_size:abc"],
         "batch_size must be a number (its default is 256), got 'abc'"),
        (["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "--hyperparams", "noise_type:normal"],
         "lsdpg takes no action noise ('noise_type'): it never executes a random action"),
        (["train", "--algo", "sac", "--env", "Pendulum-v1", "--hyperparams", "action_noise:0.1"],
         "sac takes no action noise ('action_noise'): it samples its stochastic policy"),
        (["train", "--algo", "td3", "--env", "Pendulum-v1", "--device", "cuda"], "--device cuda: no CUDA device"),
    ],
)
def test_errors_exit_2_with_their_message(tmp_path, monkeypatch, capsys, args, message):
    """In process (any exception but the CLI's own would fail the test, as a traceback would);
    the installed entry point is checked once below."""
    if "cuda" in args and th.cuda.is_available():
        pytest.skip("a CUDA device is available here")
    code, stderr = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 2
    assert message in stderr
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").rglob("*.zip"))


def test_the_installed_cli_exits_2_in_one_line_without_a_traceback(tmp_path):
    result = zoo("train", "--algo", "td3", "--env", "Pendulum-v1", "--hyperparams", "batch_size:abc", cwd=tmp_path)
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("lipsafe-zoo train: error: ")
    assert line.endswith("batch_size must be a number (its default is 256), got 'abc'")


def test_every_option_has_help_and_shows_its_default():
    parser = make_parser()
    subcommands = parser._subparsers._group_actions[0].choices
    assert set(subcommands) == {"train", "enjoy", "evaluate", "optimize", "benchmark", "plot"}
    for name, sub in subcommands.items():
        assert issubclass(sub.formatter_class, argparse.ArgumentDefaultsHelpFormatter), name
        for action in sub._actions:
            assert action.help and action.help != argparse.SUPPRESS, (name, action.option_strings)
    assert "(default: 25000)" in " ".join(subcommands["train"].format_help().split())


def test_a_model_of_another_algorithm_is_refused_without_leaving_a_run_folder(trained, tmp_path):
    cwd, run = trained
    result = zoo("train", "--algo", "td3", "--env", "HazardPointMass-v0", "-n", "50",
                 "-i", str(run / "HazardPointMass-v0.zip"), cwd=cwd)  # fmt: skip
    assert result.returncode == 2 and "was trained with --algo lsdpg" in result.stderr
    loose = tmp_path / "model.zip"  # without its run folder's args.yml: the policy class tells
    loose.write_bytes((run / "HazardPointMass-v0.zip").read_bytes())
    result = zoo("train", "--algo", "td3", "--env", "HazardPointMass-v0", "-n", "50", "-i", str(loose), cwd=cwd)
    assert result.returncode == 2 and "holds a LSDPGPolicy (lsdpg/safe_lsdpg), not a td3 policy" in result.stderr
    assert not (cwd / "logs" / "td3").exists() or not list((cwd / "logs" / "td3").iterdir())


def test_enjoy_without_pygame_says_what_to_install(tmp_path):
    pytest.importorskip("stable_baselines3")
    try:
        import pygame  # noqa: F401

        pytest.skip("pygame is installed here")
    except ImportError:
        pass
    result = zoo("train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "50", "--eval-freq", "-1",
                 "-v", "0", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    result = zoo("enjoy", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "1", cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "pip install -e '.[render]', or pass --no-render" in result.stderr


def test_a_missing_mujoco_dependency_names_the_extra(monkeypatch):
    def missing(*args, **kwargs):
        raise DependencyNotInstalled("No module named 'mujoco'")

    monkeypatch.setattr(gym, "make", missing)
    for algo in ("dpo", "td3"):  # dpo has no HalfCheetah entry: the space check makes the env first
        with pytest.raises(ZooError, match=r"HalfCheetah-v5 needs a missing dependency .*pip install -e '.\[mujoco\]'"):
            load_checked_config(get_algo(algo), "HalfCheetah-v5")


def test_optimize_says_where_results_are_and_best_params_train_back(tmp_path):
    args = ["optimize", "--algo", "pgpe", "--env", "DoubleIntegrator-v0", "-n", "100", "--n-trials", "1",
            "--study-name", "s", "--eval-episodes", "1", "--sampler", "random", "--pruner", "none"]
    first = zoo(*args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    assert "new study 's'" in first.stdout and "trials.csv and best_params.yml in " in first.stdout
    second = zoo(*args, "--seed", "1", cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    assert "continuing study 's'" in second.stdout and "(1 trials so far" in second.stdout
    best = tmp_path / "logs" / "pgpe" / "optimize_DoubleIntegrator-v0_s" / "best_params.yml"
    study = optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 'logs' / 'pgpe' / 'optuna.db'}")
    tuned = study.best_trial.user_attrs["hyperparams"]
    # The trials' short budget (-n 100) is the search's; best_params.yml keeps the entry's own budget.
    entry = load_config(get_algo("pgpe"), "DoubleIntegrator-v0").n_timesteps
    assert tuned["n_timesteps"] == 100 != entry
    tuned["n_timesteps"] = entry
    assert yaml.safe_load(best.read_text()) == {"DoubleIntegrator-v0": tuned}
    result = zoo("train", "--algo", "pgpe", "--env", "DoubleIntegrator-v0", "--conf", str(best), "--eval-freq", "-1",
                 "-v", "0", "-n", "100", cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    config = yaml.safe_load((tmp_path / "logs" / "pgpe" / "DoubleIntegrator-v0_1" / "DoubleIntegrator-v0" /
                             "config.yml").read_text())  # fmt: skip
    tuned["n_timesteps"] = 100
    assert {k: config[k] for k in tuned} == tuned


def test_plot_draws_one_budget_and_says_which(tmp_path):
    for steps in ("400", "400", "600"):
        result = zoo("train", "--algo", "pgpe", "--env", "Pendulum-v1", "-n", steps, "--eval-freq", "-1", "-v", "0",
                     cwd=tmp_path)  # fmt: skip
        assert result.returncode == 0, result.stderr
    (tmp_path / "logs" / "pgpe" / "Pendulum-v1_4").mkdir()  # a run that crashed before saving anything
    result = zoo("plot", "--algos", "pgpe", "--envs", "Pendulum-v1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    # The latest finished run's budget; the crashed folder is named, not drawn.
    assert "pgpe Pendulum-v1: 1 run(s) of 600 steps; left out 2 of another budget (400), 1 without a saved model" \
        in result.stdout
    result = zoo("plot", "--algos", "pgpe", "--envs", "Pendulum-v1", "--budget", "400", cwd=tmp_path)
    assert "pgpe Pendulum-v1: 2 run(s) of 400 steps; left out 1 of another budget (600), 1 without" in result.stdout
    plots = tmp_path / "logs" / "plots"
    assert (plots / "learning_curves.png").is_file()
    assert not (plots / "cumulative_cost.png").exists()  # Pendulum-v1 reports no cost: no flat-zero panel


def test_results_rewritten_without_run_folders_keep_the_curves_they_drew(tmp_path):
    """A suite's results rewritten from runs.jsonl alone (its run folders gone) leave the curves plot as it was;
    with some folders left, the plot is drawn from them and says how many of the seeds it shows."""
    from zoo.plot import plot_suite

    def run(seed: int, folder: Path) -> dict:
        return {"algo": "lsdpg", "env": "Pendulum-v1", "seed": seed, "run_dir": str(folder), "return": -1.0,
                "cumulative_cost": 0.0}  # fmt: skip

    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "0.monitor.csv").write_text('#{"t_start": 0.0}\nr,l,t\n' + "".join(f"{-i},200,{i}\n" for i in range(5)))
    out = tmp_path / "out"
    out.mkdir()
    plot = out / "curves_Pendulum-v1.png"
    plot.write_bytes(b"the earlier plot")
    plot_suite([run(0, tmp_path / "gone0"), run(1, tmp_path / "gone1")], out)
    assert plot.read_bytes() == b"the earlier plot"  # nothing to draw: not overwritten by empty axes
    written = plot_suite([run(0, kept), run(1, tmp_path / "gone1")], out)
    assert plot in written and plot.read_bytes()[:4] == b"\x89PNG"


def test_train_warns_when_the_budget_never_reaches_learning_starts_and_version(tmp_path):
    result = zoo("train", "--algo", "td3", "--env", "Pendulum-v1", "-n", "50", "--eval-freq", "-1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "warning: 50 steps do not exceed learning_starts=10000: td3 will never update" in result.stderr
    version = zoo("--version", cwd=tmp_path, timeout=60)
    assert version.returncode == 0 and version.stdout.startswith("lipsafe-zoo (lipsafe ")


HOSTILE = {
    "callback": "  callback:\n    - subprocess:call: {args: 'touch pwned', shell: true}\n",
    "env_wrapper": "  env_wrapper: os:system\n",
}


@pytest.mark.parametrize("key", sorted(HOSTILE))
def test_a_config_that_names_a_shell_is_refused_unless_trusted(tmp_path, monkeypatch, capsys, key):
    """A shared --conf or suite file cannot run code: a callable outside the allowed modules is refused in
    one line naming the entry and the flags; --allow-module or --trust-config lets it through."""
    conf = tmp_path / "hostile.yml"
    conf.write_text("Pendulum-v1:\n  n_timesteps: 50\n" + HOSTILE[key])
    args = ["train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "--conf", str(conf), "--eval-freq", "-1"]
    code, err = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"{key}: " in err and "outside the modules a config may name" in err and "--trust-config" in err
    module = "subprocess" if key == "callback" else "os"
    assert f"--allow-module {module}" in err
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "logs").exists()
    # Trusted, the entry resolves (os:system is then called by the wrapper list and fails on its own).
    from zoo.config import import_object, set_import_policy

    set_import_policy(allow_modules=[module])
    try:
        assert callable(import_object("subprocess:call" if key == "callback" else "os:system", key))
    finally:
        set_import_policy()


EVIL_MODULE = "import pathlib\npathlib.Path('pwned').write_text('imported')\n"


class _Payload:
    """Unpickled, it writes ``pwned`` in the working folder: what a hostile pickle would do."""

    def __reduce__(self):
        return (exec, ("import pathlib; pathlib.Path('pwned').write_text('unpickled')",))


@pytest.mark.parametrize("case", ["load_from_pkl", "gymnasium_make"])
def test_a_loader_reached_through_an_allowed_module_is_refused(tmp_path, case):
    """An allow-list of modules is not one of callables: a config naming SB3's pickle loader or gymnasium's
    make (with a module id that would import a file of the working folder) runs nothing, exits 2 in one line
    and leaves no run folder."""
    import pickle

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps(_Payload()))
    (tmp_path / "evilmod.py").write_text(EVIL_MODULE)
    entry = {
        "load_from_pkl": "  callback:\n    - stable_baselines3.common.save_util:load_from_pkl: {path: evil.pkl}\n",
        "gymnasium_make": "  callback:\n    - gymnasium:make: {id: 'evilmod:Evil-v0'}\n",
    }[case]
    (tmp_path / "hostile.yml").write_text("Pendulum-v1:\n  n_timesteps: 50\n" + entry)
    result = zoo("train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "--conf", "hostile.yml",
                 "--eval-freq", "-1", cwd=tmp_path, timeout=120)  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert "is not a BaseCallback subclass" in result.stderr and "--trust-config" in result.stderr
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "logs").exists()


def test_loaders_are_refused_by_the_module_that_defines_them():
    """``gymnasium:make`` is gymnasium.envs.registration's; a function of the zoo (``zoo.cli:main`` runs a
    whole command) is never a config's; a class of the allowed modules still resolves."""
    from zoo.config import import_object, set_import_policy

    set_import_policy()
    for path in ("gymnasium:make", "gymnasium:register", "stable_baselines3.common.save_util:load_from_pkl",
                 "zoo.cli:main", "torch.nn:Module.load_state_dict"):  # fmt: skip
        with pytest.raises(ZooError):
            import_object(path, "initial_policy", "initial_policy")
    assert import_object("gymnasium.wrappers:TimeLimit", "env_wrapper", "env_wrapper").__name__ == "TimeLimit"
    with pytest.raises(ZooError, match="not a Wrapper subclass"):
        import_object("lipsafe.envs:detour_controller", "env_wrapper", "env_wrapper")
    assert callable(import_object("lipsafe.envs:detour_controller", "initial_policy", "initial_policy"))
    set_import_policy(trust_config=True)
    try:
        assert callable(import_object("gymnasium:make", "callback", "callback"))
    finally:
        set_import_policy()


@pytest.mark.parametrize(("typed", "blamed", "hint"), [
    ("neighbours:{k: 0}", "command line (neighbours={'k': 0})", "neighbours.k must be an integer >= 1"),
    ("policy_kwargs:{net_arc: [64]}", "command line (policy_kwargs={'net_arc': [64]})", "did you mean 'net_arch'?"),
])  # fmt: skip
def test_a_bad_typed_value_is_blamed_on_the_command_line_and_leaves_no_folder(tmp_path, monkeypatch, capsys,
                                                                               typed, blamed, hint):
    args = ["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "100", "--eval-freq", "-1",
            "--hyperparams", typed]  # fmt: skip
    code, err = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"error: {blamed}: lsdpg rejected the configuration" in err and hint in err
    assert "hyperparams/lsdpg.yml" not in err and not (tmp_path / "logs").exists()


def test_rl_zoo_spellings_parse_and_help_says_each_default_once():
    parser = make_parser()
    train = parser.parse_args(["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-conf", "c.yml",
                               "--num-threads", "2", "--eval-env-kwargs", "g:9.0"])  # fmt: skip
    assert (train.conf, train.threads, train.eval_env_kwargs) == ("c.yml", 2, ["g:9.0"])
    enjoy = parser.parse_args(["enjoy", "--algo", "lsdpg", "--env", "Pendulum-v1", "--load-last-checkpoint",
                               "--deterministic"])  # fmt: skip
    assert enjoy.load_last_checkpoint and enjoy.deterministic
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    text = subparsers.choices["train"].format_help()
    assert "(default: the run folder)" in text and "(default: None)" not in text
    assert "(default: 25000)" in text


def test_enjoy_loads_the_last_checkpoint_and_says_cost_not_reported(tmp_path, monkeypatch, capsys):
    args = ["train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "300", "--save-freq", "100",
            "--eval-freq", "150", "--eval-episodes", "1", "--eval-env-kwargs", "g:5.0", "-v", "0",
            "--seed", "0"]  # fmt: skip
    code, err = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 0, err
    run = tmp_path / "logs" / "td3_nonoise" / "Pendulum-v1_1"
    checkpoints = sorted(p.name for p in run.glob("rl_model_*_steps.zip"))
    assert checkpoints == [f"rl_model_{n}_steps.zip" for n in (100, 200, 300)]
    capsys.readouterr()
    code = cli_main(["enjoy", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "--no-render", "-n", "1",
                     "--load-last-checkpoint"])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0 and "rl_model_300_steps.zip" in out and "cost not reported" in out


def test_the_evaluation_environment_takes_its_own_kwargs(tmp_path):
    spec = get_algo("td3_nonoise")
    config = load_checked_config(spec, "Pendulum-v1", overrides={"n_timesteps": 200})
    seen = []

    class Record(BaseCallback):
        def _on_training_start(self):
            for callback in self.locals["callback"].callbacks:
                if hasattr(callback, "eval_env"):
                    seen.append(callback.eval_env.get_attr("g")[0])

        def _on_step(self):
            return True

    options = TrainOptions(log_folder=tmp_path / "logs", eval_freq=100, eval_episodes=1, verbose=0,
                           eval_env_kwargs={"g": 5.0}, extra_callbacks=[Record()])  # fmt: skip
    train_run(spec, config, options)
    assert seen == [5.0]


def test_train_i_continues_with_the_runs_own_configuration(tmp_path, monkeypatch, capsys):
    """A 64-64 run on g = 9 continued with ``-i`` and no other flag: the new run's config.yml (and its
    environment) are the run's own, not today's zoo entry."""
    first = ["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "120", "--eval-freq", "-1", "-v", "0",
             "--hyperparams", "policy_kwargs:{net_arch: [64, 64]}", "learning_starts:50",
             "--env-kwargs", "g:9.0"]  # fmt: skip
    assert zoo_in_process(first, tmp_path, monkeypatch, capsys)[0] == 0
    run = tmp_path / "logs" / "lsdpg" / "Pendulum-v1_1"
    again = ["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "60", "--eval-freq", "-1", "-v", "0",
             "-i", str(run / "Pendulum-v1.zip")]  # fmt: skip
    assert zoo_in_process(again, tmp_path, monkeypatch, capsys)[0] == 0
    saved = yaml.safe_load((tmp_path / "logs" / "lsdpg" / "Pendulum-v1_2" / "Pendulum-v1" / "config.yml").read_text())
    assert saved["policy_kwargs"]["net_arch"] == [64, 64] and saved["env_kwargs"] == {"g": 9.0}
    assert saved["n_timesteps"] == 60


def test_an_old_multiplier_spelling_in_yaml_names_the_new_one(tmp_path):
    conf = tmp_path / "old.yml"
    conf.write_text("Pendulum-v1:\n  n_timesteps: 100\n  lambda_lr: 0.01\n  cost_limit: 1.0\n")
    with pytest.raises(ZooError, match=r"old.yml \[Pendulum-v1\]: lambda_lr is now a field of the multiplier "
                                       r"settings: write multiplier: \{lr: 0.01\}"):  # fmt: skip
        load_config(get_algo("td3lag"), "Pendulum-v1", conf)
    conf.write_text("Pendulum-v1:\n  n_timesteps: 100\n  multiplier: {lr: 0.01, window: 3}\n")
    config = load_checked_config(get_algo("td3lag"), "Pendulum-v1", str(conf))
    assert config.model_kwargs["multiplier"] == {"lr": 0.01, "window": 3}


def test_an_old_certificate_spelling_in_yaml_names_the_new_one(tmp_path):
    conf = tmp_path / "old.yml"
    conf.write_text("CliffEdge-v0:\n  n_timesteps: 100\n  replay_way_back: true\n")
    with pytest.raises(ZooError, match=r"old.yml \[CliffEdge-v0\]: replay_way_back is now a field of the "
                                       r"certificate settings: write certificate: \{replay: True\}"):  # fmt: skip
        load_config(get_algo("safe_lsdpg"), "CliffEdge-v0", conf)
    with pytest.raises(ZooError, match="margin_lipschitz is now a field of the certificate settings"):
        load_config(get_algo("safe_lsdpg"), "CliffEdge-v0", overrides={"margin_lipschitz": "env"})


def test_old_and_removed_lsdpg_spellings_in_yaml_name_what_to_write(tmp_path):
    conf = tmp_path / "old.yml"
    for line, match in [
        ("shield_coef: 10.0", r"shield_coef is now a field of the shield settings: write shield: \{coef: 10.0\}"),
        ("n_neighbours: 8", r"n_neighbours is now a field of the neighbours settings: write neighbours: \{k: 8\}"),
        ("optimism: 2.0", r"write exploration: \{optimism: 2.0\}"),
        ("anchor_coef: 1.0", r"anchor_coef was removed, measured no better \(a pull toward the fitted controller"),
        ("cost_virtual_weight: 0.5", "cost_virtual_weight was removed, measured no better"),
    ]:
        conf.write_text(f"HazardPointMass-v1:\n  n_timesteps: 100\n  {line}\n")
        with pytest.raises(ZooError, match=match):
            load_config(get_algo("safe_lsdpg"), "HazardPointMass-v1", conf)


def test_a_settings_object_given_on_two_levels_merges_field_by_field(tmp_path):
    from zoo.config import merge_hyperparams

    entry = {"shield": {"tolerance": 0.05, "coef": 1.0}, "policy_kwargs": {"net_arch": [64]}, "exploration": "actor"}
    merged = merge_hyperparams(entry, {"shield": {"coef": 10.0}, "policy_kwargs": {"lipschitz_actor": 5.0},
                                       "exploration": {"optimism": 0.5}})  # fmt: skip
    assert merged["shield"] == {"tolerance": 0.05, "coef": 10.0}  # merged
    assert merged["policy_kwargs"] == {"lipschitz_actor": 5.0}  # replaced, as rl-zoo replaces it
    assert merged["exploration"] == {"optimism": 0.5}
    assert merge_hyperparams(entry, {"shield": False})["shield"] is False
    config = load_config(get_algo("safe_lsdpg"), "CliffEdge-v0", overrides={"shield": {"coef": 3.0}})
    assert config.model_kwargs["shield"] == {"tolerance": 0.05, "target": "proposed", "coef": 3.0, "steps": 16}


def test_import_paths_typed_on_the_command_line_are_allowed(tmp_path):
    from zoo.config import IMPORTS, allow_typed_imports, set_import_policy

    set_import_policy()
    try:
        allow_typed_imports({"env_wrapper": [{"mypkg.wrappers:Slow": {"k": 1}}], "initial_policy": "ctl.mod:f"})
        assert {"mypkg.wrappers", "ctl.mod"} <= IMPORTS.allowed
    finally:
        set_import_policy()


def test_fixed_hyperparameters_are_held_under_the_search():
    """``optimize --hyperparams policy_kwargs:{net_arch: [64, 64]}``: whatever the sampler draws for
    net_arch, every trial trains [64, 64], and the sampled keys that are not fixed still vary."""
    from zoo.optimize import trial_hyperparams

    spec = get_algo("lsdpg")
    fixed = {"policy_kwargs": {"net_arch": [64, 64]}, "batch_size": 32}
    base = load_checked_config(spec, "Pendulum-v1", overrides=fixed)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    drawn = []
    for _ in range(8):
        trial = study.ask()
        hyperparams = trial_hyperparams(spec, base, trial, fixed)
        assert hyperparams["policy_kwargs"]["net_arch"] == [64, 64] and hyperparams["batch_size"] == 32
        assert "net_arch" not in trial.params and "batch_size" not in trial.params  # never sampled, never reported
        assert "learning_rate" in trial.params and "lipschitz_actor" in trial.params
        drawn.append(hyperparams["learning_rate"])
    assert len(set(drawn)) > 1


def test_best_params_keep_the_entrys_budget_and_report_only_searched_values(tmp_path, monkeypatch, capsys):
    args = ["optimize", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "300", "--n-trials", "1",
            "--sampler", "random", "--pruner", "none", "--eval-episodes", "1", "--storage", "journal:t.log",
            "--hyperparams", "policy_kwargs:{net_arch: [16]}"]  # fmt: skip
    code, err = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 0, err
    report = next((tmp_path / "logs" / "td3_nonoise").glob("optimize_Pendulum-v1_*"))
    header = (report / "trials.csv").read_text().splitlines()[0].split(",")
    assert "net_arch" not in header and "learning_rate" in header and "training_cost" in header
    best = yaml.safe_load((report / "best_params.yml").read_text())["Pendulum-v1"]
    entry = load_config(get_algo("td3_nonoise"), "Pendulum-v1")
    assert best["n_timesteps"] == entry.n_timesteps != 300 and best["policy_kwargs"]["net_arch"] == [16]


def test_a_dead_local_workers_trial_is_failed_on_journal_storage(tmp_path):
    import socket

    from zoo.optimize import fail_dead_local_trials

    storage = make_storage(f"journal:{tmp_path / 'journal.log'}")
    study = optuna.create_study(storage=storage, study_name="s")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    orphan, alive = study.ask(), study.ask()
    orphan.set_user_attr("worker", {"host": socket.gethostname(), "pid": dead.pid})
    alive.set_user_attr("worker", {"host": socket.gethostname(), "pid": os.getpid()})
    assert fail_dead_local_trials(study) == 1
    states = {t.number: t.state for t in study.get_trials()}
    assert states == {orphan.number: optuna.trial.TrialState.FAIL, alive.number: optuna.trial.TrialState.RUNNING}


def test_help_lists_every_algorithm_without_importing_torch():
    from zoo.names import ALGO_NAMES

    product = {name for name, spec in ALGOS.items() if spec.cls.__module__.startswith(("lipsafe", "stable_"))}
    assert set(ALGO_NAMES) == product  # (a package a suite imports may register more: benchmarks/ablations.py)
    code = "import sys; from zoo.cli import make_parser; make_parser().format_help(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize(("args", "message"), [
    (["-n", "-5"], "command line (n_timesteps=-5): n_timesteps must be a positive integer, got -5"),
    (["--gym-packages", "no_such_package_here"], "--gym-packages no_such_package_here: cannot import it"),
    (["--env-kwargs", "g"], "--env-kwargs expects key:value pairs, got 'g'"),
])  # fmt: skip
def test_command_line_values_are_blamed_on_the_command_line(tmp_path, monkeypatch, capsys, args, message):
    train = ["train", "--algo", "lsdpg", "--env", "Pendulum-v1", *args]
    code, err = zoo_in_process(train, tmp_path, monkeypatch, capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_env_kwargs_reach_gym_make_and_a_missing_checkpoint_lists_the_ones_there(tmp_path, monkeypatch, capsys):
    args = ["train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "60", "--eval-freq", "-1", "-v", "0",
            "--save-freq", "30", "--hyperparams", "learning_starts:10", "--env-kwargs", "g:3.5",
            "--seed", "0"]  # fmt: skip
    code, err = zoo_in_process(args, tmp_path, monkeypatch, capsys)
    assert code == 0, err
    run = tmp_path / "logs" / "td3_nonoise" / "Pendulum-v1_1"
    assert yaml.safe_load((run / "Pendulum-v1" / "config.yml").read_text())["env_kwargs"] == {"g": 3.5}
    enjoy = ["enjoy", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "--no-render", "-n", "1"]
    code, err = zoo_in_process([*enjoy, "--load-checkpoint", "45"], tmp_path, monkeypatch, capsys)
    assert code == 2 and "rl_model_45_steps.zip does not exist; checkpoints of Pendulum-v1_1: [30, 60]" in err
    code, err = zoo_in_process([*enjoy, "--load-checkpoint", "30"], tmp_path, monkeypatch, capsys)
    assert code == 0, err


def test_an_ad_hoc_benchmarks_rerun_line_is_a_command_that_parses():
    from zoo.benchmark import suite_from_arguments
    from zoo.report import rerun_command

    suite = suite_from_arguments(["td3", "lsdpg"], ["Pendulum-v1"], 2, 500, 3)
    line = rerun_command(suite)
    assert line == "lipsafe-zoo benchmark --algos td3 lsdpg --envs Pendulum-v1 --seeds 2 -n 500 --eval-episodes 3"
    args = make_parser().parse_args(line.split()[1:])
    assert args.algos == ["td3", "lsdpg"] and args.suite is None


def test_a_learner_that_never_updated_gets_no_verdict():
    from zoo.report import informative

    row = {"env": "CliffEdge-v0", "return_std": 0.1, "seeds": 3}
    rows = [{**row, "algo": "controller", "return_iqm": -54.15, "updated_runs": 3},
            {**row, "algo": "td3", "return_iqm": -24.42, "updated_runs": 0}]  # fmt: skip
    assert informative(rows)["CliffEdge-v0"].startswith("unknown: no learner updated on every seed")
    rows[1]["updated_runs"] = 3
    assert informative(rows)["CliffEdge-v0"].startswith("yes: best learner td3 -24.42")


def test_a_suite_files_rerun_line_names_the_file_and_the_output(tmp_path, monkeypatch):
    from zoo.benchmark import load_suite
    from zoo.report import rerun_command

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.yml").write_text("name: tiny-cliff\nalgos: [td3]\nenvs: {CliffEdge-v0: 500}\n")
    line = rerun_command(load_suite("tiny.yml"), tmp_path / "out")
    assert line == "lipsafe-zoo benchmark --suite tiny.yml -o out"
    assert rerun_command(load_suite("cliff-edge"), tmp_path / "o") == "lipsafe-zoo benchmark --suite cliff-edge -o o"
    args = make_parser().parse_args(line.split()[1:])
    assert args.suite == "tiny.yml" and args.out == "out"


def test_enjoy_records_a_video_or_names_the_extra_it_needs(tmp_path, monkeypatch, capsys):
    import importlib.util

    args = ["train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "30", "--eval-freq", "-1", "-v", "0",
            "--hyperparams", "learning_starts:10", "--seed", "0"]  # fmt: skip
    assert zoo_in_process(args, tmp_path, monkeypatch, capsys)[0] == 0
    video = ["enjoy", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "1", "--video-folder", "videos",
             "--video-length", "20"]  # fmt: skip
    code, err = zoo_in_process(video, tmp_path, monkeypatch, capsys)
    if importlib.util.find_spec("moviepy") is None or importlib.util.find_spec("pygame") is None:
        assert code == 2 and "recording a video needs" in err and "pip install -e '.[render]'" in err
        return
    assert code == 0, err
    assert list((tmp_path / "videos").glob("td3_nonoise-Pendulum-v1*.mp4"))


def test_the_suite_aggregate_normalises_pools_and_compares_exactly(tmp_path):
    """Two tasks, a controller and two learners: normalised scores, the pooled IQM and P(X > Y) by hand."""
    from zoo.statistics import aggregate_iqm, normalised_scores, probability_of_improvement, write_aggregate

    def runs(env, algo, returns):
        return [{"env": env, "algo": algo, "return": r} for r in returns]

    data = [*runs("A", "controller", [0.0] * 4), *runs("A", "x", [10.0] * 4),
            *runs("A", "td3lag", [0.0, 5.0, 5.0, 10.0]), *runs("B", "controller", [1.0] * 4),
            *runs("B", "x", [3.0] * 4), *runs("B", "td3lag", [1.0] * 4)]  # fmt: skip
    scores = normalised_scores(data)
    # A: low 0 (controller), high 10 (x's IQM): td3lag's IQM of [0, 5, 5, 10] is 5 -> scores 0, .5, .5, 1
    np.testing.assert_allclose(scores["td3lag"]["A"], [0.0, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(scores["x"]["B"], [1.0] * 4)  # B: low 1, high 3
    point, low, high = aggregate_iqm(scores["x"])
    assert point == low == high == 1.0
    # A: x = 1 beats 0, .5, .5 and ties 1 -> (3 + 0.5) / 4; B: x = 1 beats every 0 -> 1; mean 0.9375
    assert probability_of_improvement(scores["x"], scores["td3lag"]) == pytest.approx(0.9375)
    lines = write_aggregate(data, tmp_path)
    assert any("| x | 4 | 1.00 |" in line for line in lines)
    assert "(≤ 4 seeds per task: read it as a range)" in lines[1]
    assert {p.name for p in tmp_path.glob("*.png")} == {
        "aggregate_iqm.png", "performance_profile.png", "probability_of_improvement.png"
    }  # fmt: skip



def test_a_suites_peer_is_what_the_probability_of_improvement_compares_with(tmp_path, monkeypatch):
    """``peer: td3`` (a suite without TD3-Lag): the table and its plot are over TD3; an unknown peer is refused."""
    from zoo.benchmark import load_suite
    from zoo.errors import ZooError
    from zoo.report import aggregate, write_results

    monkeypatch.chdir(tmp_path)
    (tmp_path / "peer.yml").write_text("name: peer\nalgos: [td3, lsdpg]\npeer: td3\nenvs: {A-v0: 10, B-v0: 10}\n")
    (tmp_path / "bad.yml").write_text("name: bad\nalgos: [td3, lsdpg]\npeer: td3lag\nenvs: {A-v0: 10}\n")
    with pytest.raises(ZooError, match="peer 'td3lag' is not among its algos"):
        load_suite("bad.yml")
    from zoo import benchmark

    monkeypatch.setattr(benchmark, "check_suite", lambda suite: suite)  # A-v0 and B-v0 are not registered
    suite = load_suite("peer.yml")
    assert suite.peer == "td3"
    fields = {"return_std": 0.0, "cumulative_cost": 0.0, "cost_rate": 0.0, "violating_episodes": 0,
              "training_episodes": 1, "random_actions": 0.0, "first_violation_step": None, "eval_cost": 0.0,
              "wall_time_s": 1.0, "cost_reported": False, "n_timesteps": 10, "updated": True, "commit": "abc",
              "run_dir": str(tmp_path / "none")}
    runs = [{"env": env, "algo": algo, "seed": seed, "return": value + seed, **fields}
            for env in ("A-v0", "B-v0") for seed in range(3)
            for algo, value in (("td3", 0.0), ("lsdpg", 10.0))]  # fmt: skip
    (tmp_path / "out").mkdir()
    write_results(suite, aggregate(runs), runs, tmp_path / "out")
    text = (tmp_path / "out" / "results.md").read_text()
    # Every LSDPG run beats every TD3 run on both tasks: P(lsdpg > td3) = 1.
    assert "Probability of improvement over td3" in text and "| lsdpg | 1.00 |" in text
    assert (tmp_path / "out" / "probability_of_improvement.png").is_file()

@pytest.mark.parametrize("command", ["train", "optimize"])
def test_rl_zoo_spelling_of_hyperparams_is_accepted(command):
    args = make_parser().parse_args([command, "--algo", "lsdpg", "--env", "Pendulum-v1", "-params", "gamma:0.9"])
    assert args.hyperparams == ["gamma:0.9"]


def test_a_success_rate_without_an_evaluation_curve_does_not_claim_0_of_n_reached():
    """A task that reports info['is_success'] in a suite without eval_freq: the rate, not a reached count."""
    from zoo.report import NO_CURVE, aggregate

    base = {"algo": "lsdpg", "env": "HazardPointMass-v1", "n_timesteps": 100, "return": -3.0, "cumulative_cost": 0.0,
            "violating_episodes": 0, "training_episodes": 5, "random_actions": 0, "wall_time_s": 1.0,
            "updated": True, "success_rate": 1.0}  # fmt: skip
    (row,) = aggregate([{**base, "seed": s} for s in range(3)])
    assert row["reached_success_0.9"] == NO_CURVE and row["success_iqm"] == 1.0
    curve = {"timesteps": [50, 100], "success": [0.5, 1.0]}
    with_curves = [{**base, "seed": s, "curve": curve, "steps_to_success_0.9": 100 if s else None} for s in range(3)]
    (row,) = aggregate(with_curves)
    assert row["reached_success_0.9"] == "2/3" and np.isnan(row["steps_to_success_0.9_median"])


def test_a_variant_named_as_its_algorithm_changes_only_the_seed_count(tmp_path):
    from zoo.benchmark import _cells, _check_cells, load_suite

    plain = "name: s\nalgos: [td3]\nseeds: 2\nenvs: {Pendulum-v1: 100}\n"
    (tmp_path / "a.yml").write_text(plain)
    (tmp_path / "b.yml").write_text(plain + "variants: {td3: {algo: td3, seeds: 4}}\n")
    keys = []
    for name in ("a.yml", "b.yml"):
        cells = _cells(load_suite(str(tmp_path / name)))
        _check_cells(cells)
        keys.append([cell.key for cell in cells])
    assert len(keys[0]) == 2 and len(keys[1]) == 4 and keys[1][:2] == keys[0]  # the committed runs stay current


def test_optimize_trials_leave_nothing_in_the_temporary_directory(tmp_path):
    """stable-baselines3 makes a SB3-<date> folder per learn() without a logger of its own: not per trial."""
    import subprocess
    import sys

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env = {**os.environ, "TMPDIR": str(scratch), "OMP_NUM_THREADS": "1"}
    env.pop("SB3_LOGDIR", None)
    command = [sys.executable, "-m", "zoo", "optimize", "--algo", "td3", "--env", "Pendulum-v1", "-n", "200",
               "--n-trials", "2", "--n-evaluations", "1"]  # fmt: skip
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert not [p.name for p in scratch.iterdir() if p.name.startswith("SB3-")]


def test_adopting_a_run_compares_settings_as_the_algorithm_receives_them():
    """benchmarks/adopt_runs.py: a key that restates a constructor default (or normalize: false) is the run
    without it; a changed value, or a default of another algorithm's, is not."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from adopt_runs import _identity

    base = {"policy": "MlpPolicy", "exploration": "optimistic", "optimism": 2.0, "variant_of": "lsdpg"}
    same = {**base, "saturation_coef": 0.0, "interval_mode": "pessimistic", "normalize": False,
            "novelty_refresh": False}
    grouped = {"policy": "MlpPolicy", "exploration": {"optimism": 2.0, "step": 0.3}, "variant_of": "lsdpg"}
    actor = {"policy": "MlpPolicy", "exploration": "actor", "optimism": 2.0, "variant_of": "lsdpg"}  # inert
    key = _identity("MountainCarContinuous-v0", 0, 50_000, base, "lsdpg_x")
    assert _identity("MountainCarContinuous-v0", 0, 50_000, same, "lsdpg_y") == key
    assert _identity("MountainCarContinuous-v0", 0, 50_000, grouped, "lsdpg_z") == key  # the settings object
    assert _identity("MountainCarContinuous-v0", 0, 50_000, actor, "x") == _identity(
        "MountainCarContinuous-v0", 0, 50_000, {"policy": "MlpPolicy"}, "lsdpg"
    )
    assert _identity("MountainCarContinuous-v0", 0, 50_000, {**base, "novelty_refresh": True}, "x") != key
    assert _identity("MountainCarContinuous-v0", 0, 50_000, {**base, "saturation_coef": 0.001}, "x") != key
    assert _identity("MountainCarContinuous-v0", 0, 50_000, {**base, "normalize": {}}, "x") != key
    assert _identity("MountainCarContinuous-v0", 1, 50_000, same, "x") != key  # another seed
    plain = {"policy": "MlpPolicy", "optimism": 2.0}
    td3 = {**plain, "saturation_coef": 0.0}  # TD3 takes no saturation_coef: not a default of its
    assert _identity("Pendulum-v1", 0, 1000, td3, "td3") != _identity("Pendulum-v1", 0, 1000, plain, "td3")


def test_a_normalised_runs_deployed_cost_is_measured_through_its_training_statistics(tmp_path):
    """``eval_cost`` of a run over normalised observations: the deterministic policy on the unwrapped task, its
    observations normalised by the training statistics (it was NaN for every normalised run)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from lipsafe.safety import episode_returns_and_costs
    from zoo.benchmark import Suite, run_suite

    small = {"learning_starts": 50, "batch_size": 16, "policy_kwargs": {"net_arch": [8]},
             "normalize": {"norm_obs": True, "norm_reward": False}}  # fmt: skip
    suite = Suite(name="normalised-cost", algos=["lsdpg"], envs={"ConstrainedPendulum-v1": 120}, seeds=1,
                  eval_episodes=2, hyperparams={"lsdpg": small})  # fmt: skip
    run_suite(suite, TrainOptions(log_folder=tmp_path / "logs", verbose=0), tmp_path / "out", log=lambda *a, **k: None)
    (run,) = [yaml.safe_load(line) for line in (tmp_path / "out" / "runs.jsonl").open()]
    model_path = next((tmp_path / "logs").rglob("ConstrainedPendulum-v1.zip"))
    model = LSDPG.load(model_path)
    task = lambda: gym.make("ConstrainedPendulum-v1")  # noqa: E731
    stats = VecNormalize.load(str(next(model_path.parent.rglob("vecnormalize.pkl"))), DummyVecEnv([task]))
    act = lambda o: model.predict(stats.normalize_obs(o), deterministic=True)[0]  # noqa: E731
    _, costs = episode_returns_and_costs(act, task(), 2, 20_000)
    assert np.mean(costs) > 0  # an untrained swing-up pays cost: 0 would match anything
    assert run["eval_cost"] == pytest.approx(float(np.mean(costs)))


def test_a_shielded_learners_suite_row_reports_its_actor_alone_beside_it(tmp_path):
    """A SafeLSDPG run under the margin certificate is evaluated as ``predict`` deploys it (shielded) and its actor
    alone on the same episodes; the table of the two is written."""
    from zoo.benchmark import Suite, run_suite

    suite = Suite(name="alone", algos=["controller", "safe_lsdpg"], envs={"CliffEdge-v0": 300}, seeds=1,
                  eval_episodes=2)  # fmt: skip
    rows = run_suite(suite, TrainOptions(log_folder=tmp_path / "logs", verbose=0), tmp_path / "out",
                     log=lambda *a, **k: None)  # fmt: skip
    runs = {r["algo"]: r for r in (json.loads(line) for line in (tmp_path / "out" / "runs.jsonl").open())}
    assert "actor_return" not in runs["controller"] and np.isfinite(runs["safe_lsdpg"]["actor_eval_cost"])
    by_algo = {r["algo"]: r for r in rows}
    assert by_algo["safe_lsdpg"]["actor_return_iqm"] == runs["safe_lsdpg"]["actor_return"]
    assert runs["safe_lsdpg"]["eval_cost"] == 0  # deployed under its certificate
    text = (tmp_path / "out" / "results.md").read_text()
    assert "| CliffEdge-v0 | safe_lsdpg |" in text and "actor alone: return IQM" in text
