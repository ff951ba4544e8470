"""Distributed tuning on a real PostgreSQL server: two ``optimize`` workers on one study, and a worker
killed mid-trial. ``bash .ci/run`` starts a throwaway server (``.ci/postgres``) and sets
``LIPSAFE_TEST_POSTGRES``; without it these tests are skipped."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid

import optuna
import pytest
from optuna.storages import RetryFailedTrialCallback
from optuna.trial import TrialState

URL = os.environ.get("LIPSAFE_TEST_POSTGRES")
pytestmark = pytest.mark.skipif(not URL, reason="LIPSAFE_TEST_POSTGRES is not set (bash .ci/postgres start)")
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}


def worker(cwd, study: str, steps: int, trials: int) -> subprocess.Popen:
    args = ["optimize", "--algo", "pgpe", "--env", "DoubleIntegrator-v0", "-n", str(steps), "--n-trials", str(trials),
            "--storage", URL, "--study-name", study, "--sampler", "random", "--pruner", "none", "--eval-episodes",
            "1", "--heartbeat", "1", "--seed", "0"]  # fmt: skip
    return subprocess.Popen([sys.executable, "-m", "zoo", *args], cwd=cwd, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def test_two_workers_record_every_trial_once_without_repeating_each_other(tmp_path):
    study_name = f"two-{uuid.uuid4().hex[:8]}"
    workers = [worker(tmp_path, study_name, 300, 2) for _ in range(2)]  # the same command, the same --seed
    for process in workers:
        _, err = process.communicate(timeout=300)
        assert process.returncode == 0, err
    study = optuna.load_study(study_name=study_name, storage=URL)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 4
    assert sorted(t.number for t in study.trials) == [0, 1, 2, 3]
    params = {tuple(sorted(t.params.items())) for t in study.trials}
    assert len(params) == 4  # distinct sampler seeds per worker: no trial proposed twice


def test_a_worker_killed_mid_trial_leaves_a_failed_trial_that_the_next_worker_retries(tmp_path):
    study_name = f"kill-{uuid.uuid4().hex[:8]}"
    victim = worker(tmp_path, study_name, 1_000_000, 1)  # a trial far longer than the test
    deadline = time.time() + 120
    running = []
    while time.time() < deadline and not running:
        time.sleep(0.5)
        try:
            study = optuna.load_study(study_name=study_name, storage=URL)
        except KeyError:  # not created yet
            continue
        # Running with its parameters drawn: killed before that, the retry would draw its own.
        running = [t for t in study.trials if t.state == TrialState.RUNNING and t.params]
    assert running, "the victim never started a trial"
    victim.kill()  # SIGKILL: no cleanup, the trial stays RUNNING in the database
    victim.communicate(timeout=60)
    time.sleep(3)  # past the grace period (2 x the 1 s heartbeat)
    survivor = worker(tmp_path, study_name, 300, 1)
    _, err = survivor.communicate(timeout=300)
    assert survivor.returncode == 0, err
    study = optuna.load_study(study_name=study_name, storage=URL)
    killed = study.trials[running[0].number]
    assert killed.state == TrialState.FAIL
    retries = [t for t in study.trials if RetryFailedTrialCallback.retried_trial_number(t) == killed.number]
    assert len(retries) == 1 and retries[0].params == killed.params
    assert retries[0].state == TrialState.COMPLETE  # the study survived: the next worker ran it again
