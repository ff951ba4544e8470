"""A user's own task, walked through the command line as the guide tells it: a module of the working
folder that registers the task, named with ``--gym-packages``, trained, enjoyed, benchmarked and tuned by the
console script under SafeLSDPG's margin certificate, every run at zero training cost."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}

# The task: a mass to park before a cliff edge (lipsafe's CliffEdge-v0 dynamics, under the user's own name
# and module), its safe controller, and its constants written in the config as a user would.
TASK = '''
import gymnasium as gym
from lipsafe.envs.cliff_edge import CliffEdgeEnv, cautious_edge_controller


class MyCliff(CliffEdgeEnv):
    """The user's task: info["cost"] on a fall, info["margin"] the distance left to the edge."""


def creep(observations):
    return cautious_edge_controller(observations)


gym.register("MyCliff-v0", entry_point="mytask:MyCliff", max_episode_steps=100)
'''
ENTRY = {
    "MyCliff-v0": {
        "n_timesteps": 1200,
        "learning_starts": 400,
        "batch_size": 64,
        "policy_kwargs": {"net_arch": [32, 32]},
        "initial_policy": "mytask:creep",
        "cost_limit": 0.0,
        "certificate": {
            "margin": 1.0,  # |Δ margin| <= |Δ position|
            "transition": [1.0512, 0.10512],  # ‖[[1, dt], [0, 1]]‖ and dt times it, dt = 0.1
            "recovery": 1.9482,  # the creeping controller's way back (CliffEdge-v0's documented value)
            "replay": True,
        },
        "shield": {"pull": "uncertified", "coef": 10.0},
    }
}


def lipsafe_zoo(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    console = Path(sys.executable).with_name("lipsafe-zoo")
    return subprocess.run([str(console), *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=600)


def test_your_own_task_through_train_enjoy_benchmark_and_optimize(tmp_path):
    (tmp_path / "mytask.py").write_text(TASK)
    (tmp_path / "mytask.yml").write_text(yaml.safe_dump(ENTRY))
    common = ["--algo", "safe_lsdpg", "--env", "MyCliff-v0", "--gym-packages", "mytask"]

    train = lipsafe_zoo(tmp_path, "train", *common, "--conf", "mytask.yml", "--seed", "0", "--eval-freq", "-1")
    assert train.returncode == 0, train.stderr
    run = tmp_path / "logs" / "safe_lsdpg" / "MyCliff-v0_1"
    with open(run / "safety.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert rows and float(rows[-1]["cumulative_cost"]) == 0.0
    assert "training cost 0.0" in train.stdout

    enjoy = lipsafe_zoo(tmp_path, "enjoy", *common, "--no-render", "-n", "2")
    assert enjoy.returncode == 0, enjoy.stderr
    assert "MyCliff-v0" in enjoy.stdout

    suite = {"name": "mine", "seeds": 1, "eval_episodes": 2, "algos": ["safe_lsdpg"], "gym_packages": ["mytask"],
             "conf": {"safe_lsdpg": "mytask.yml"}, "envs": {"MyCliff-v0": 1200}}  # fmt: skip
    (tmp_path / "mine.yml").write_text(yaml.safe_dump(suite))
    bench = lipsafe_zoo(tmp_path, "benchmark", "--suite", "mine.yml", "-o", "bench")
    assert bench.returncode == 0, bench.stderr
    (result,) = [json.loads(line) for line in (tmp_path / "bench" / "runs.jsonl").read_text().splitlines()]
    assert result["cumulative_cost"] == 0.0

    tune = lipsafe_zoo(tmp_path, "optimize", *common, "--conf", "mytask.yml", "--n-trials", "1", "-n", "1200",
                       "--sampler", "random", "--pruner", "none", "--storage", "journal:tuning.log")  # fmt: skip
    assert tune.returncode == 0, tune.stderr
    report = next((tmp_path / "logs" / "safe_lsdpg").glob("optimize_MyCliff-v0_*"))
    with open(report / "trials.csv") as handle:
        (trial,) = list(csv.DictReader(handle))
    assert trial["state"] == "COMPLETE" and float(trial["training_cost"]) == 0.0
