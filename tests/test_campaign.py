"""Benchmark campaigns on Ray (zoo/campaign.py): a local Ray with two workers gives the serial run's rows,
and a worker killed mid-cell is retried with every cell recorded exactly once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
SUITE = """
name: {name}
seeds: 2
eval_episodes: 2
algos: [td3_nonoise, lsdpg]
hyperparams:
  td3_nonoise: {{learning_starts: 50, policy_kwargs: {{net_arch: [16]}}}}
  lsdpg: {{learning_starts: 50, policy_kwargs: {{net_arch: [16]}}}}
envs:
  Pendulum-v1: {steps}
"""


def benchmark(cwd: Path, *args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "zoo", "benchmark", *args], cwd=cwd, env=ENV, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **popen)  # fmt: skip


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_a_suite_on_a_local_ray_gives_the_serial_runs_rows(tmp_path):
    (tmp_path / "suite.yml").write_text(SUITE.format(name="tiny", steps=300))
    serial = benchmark(tmp_path, "--suite", "suite.yml", "-f", "logs_serial", "-o", "serial")
    on_ray = benchmark(tmp_path, "--suite", "suite.yml", "-f", "logs_ray", "-o", "ray", "--ray")
    outputs = {}
    for process in (serial, on_ray):
        outputs[process.pid], err = process.communicate(timeout=600)
        assert process.returncode == 0, err
    assert "4 cell(s) in " in outputs[on_ray.pid] and "(the serial run)" in outputs[on_ray.pid]  # the speed-up
    a = {r["key"]: r for r in rows(tmp_path / "serial" / "runs.jsonl")}
    b = {r["key"]: r for r in rows(tmp_path / "ray" / "runs.jsonl")}
    assert len(a) == len(b) == 4 and a.keys() == b.keys()
    # The embedded Ray's session folder (named by the driver's pid) is gone after a campaign without failures.
    assert not list(Path("/tmp").glob(f"lipsafe-ray-{on_ray.pid}-*"))
    assert not list(Path("/tmp/ray").glob(f"session_*_{on_ray.pid}"))
    for key in a:
        assert (a[key]["return"], a[key]["cumulative_cost"], a[key]["n_timesteps"]) == (
            b[key]["return"], b[key]["cumulative_cost"], b[key]["n_timesteps"]
        )  # fmt: skip
    # A finished campaign resumes to nothing: the same command runs no cell again.
    again = benchmark(tmp_path, "--suite", "suite.yml", "-f", "logs_ray", "-o", "ray", "--ray")
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0 and len(rows(tmp_path / "ray" / "runs.jsonl")) == 4, err


def _cell_workers() -> list:
    found = []
    for process in psutil.process_iter(["cmdline"]):
        cmdline = " ".join(process.info["cmdline"] or [])
        if "ray::_cell_task" in cmdline:
            found.append(process)
    return found


def test_a_worker_killed_mid_cell_is_retried_and_every_cell_recorded_once(tmp_path):
    (tmp_path / "suite.yml").write_text(SUITE.format(name="killed", steps=3000))
    process = benchmark(tmp_path, "--suite", "suite.yml", "-o", "out", "--ray")
    deadline, killed = time.time() + 300, None
    while time.time() < deadline and killed is None and process.poll() is None:
        runs = list((tmp_path / "logs" / "killed").glob("*/Pendulum-v1_*/0.monitor.csv"))
        workers = _cell_workers()
        if runs and workers:  # a cell is training: kill its worker as a lost machine would die
            killed = workers[0]
            killed.send_signal(signal.SIGKILL)
        time.sleep(0.5)
    assert killed is not None, "no Ray worker ran a cell"
    _, err = process.communicate(timeout=900)
    assert process.returncode == 0, err
    recorded = rows(tmp_path / "out" / "runs.jsonl")
    assert len(recorded) == 4 and len({r["key"] for r in recorded}) == 4
    assert not any("failed" in r for r in recorded)
