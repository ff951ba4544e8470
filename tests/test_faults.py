"""Nothing lost, nothing silently wrong: kills inside every kind of save and at random points of
training leave only loadable files; every checkpoint resumes at its own step; SIGTERM and a group
Ctrl-C save and exit cleanly; non-finite data fails in one line with the model so far kept."""

from __future__ import annotations

import os
import pickle
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.vec_env import VecNormalize

from lipsafe import LSDPG, SafeLSDPG, TD3Lag
from lipsafe.envs import NonFiniteAt

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
TRAIN = ["train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "400", "--seed", "0", "--save-freq", "100",
         "--eval-freq", "100", "--eval-episodes", "1", "--save-replay-buffer", "-v", "0", "--hyperparams",
         "learning_starts:50", "normalize:true", "policy_kwargs:{net_arch: [16]}"]  # fmt: skip
RUN = Path("logs") / "lsdpg" / "HazardPointMass-v0_1"

# Imported by the child before the zoo: the AT-th call of one writer writes half its bytes, then the
# process dies as under kill -9 (no cleanup, no finally blocks).
KILLER = """
import io, os, pickle
from stable_baselines3.common import base_class, off_policy_algorithm
from stable_baselines3.common.vec_env import VecNormalize

WRITER, AT = os.environ["KILL_WRITER"], int(os.environ["KILL_AT"])
calls = 0

def torn(path, payload):
    global calls
    calls += 1
    if calls < AT:
        with open(path, "wb") as f:
            f.write(payload)
        return
    with open(path, "wb") as f:
        f.write(payload[: len(payload) // 2])
    os._exit(137)

def buffered(original):
    def write(path, *args, **kwargs):
        buffer = io.BytesIO()
        original(buffer, *args, **kwargs)
        torn(path, buffer.getvalue())
    return write

if WRITER == "zip":
    base_class.save_to_zip_file = buffered(base_class.save_to_zip_file)
elif WRITER == "pkl":
    off_policy_algorithm.save_to_pkl = buffered(off_policy_algorithm.save_to_pkl)
else:
    VecNormalize.save = lambda self, path: torn(path, pickle.dumps(self))
"""


def interruptible() -> None:
    """In the child before exec: SIGINT handled as a terminal's Ctrl-C (a background job of a shell
    without job control inherits it ignored, and Python then installs no handler for it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_zoo(cwd: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    killing = "KILL_WRITER" in env
    code = "import sys, killer; from zoo.cli import main; sys.exit(main(sys.argv[1:]))" if killing else None
    command = [sys.executable, "-c", code, *args] if code else [sys.executable, "-m", "zoo", *args]
    return subprocess.run(command, cwd=cwd, env={**ENV, **env}, capture_output=True, text=True, timeout=300)


def check_every_file_loads(run: Path) -> int:
    """Open every file a user (or ``-i``) would read; return how many were checked."""
    venv = make_vec_env("HazardPointMass-v0", n_envs=1)
    checked = 0
    for path in sorted(p for p in run.rglob("*") if p.is_file() and not p.name.startswith(".")):
        if path.suffix == ".zip":
            LSDPG.load(path)
        elif "vecnormalize" in path.name:
            VecNormalize.load(str(path), venv)
        elif path.suffix == ".pkl":
            load_from_pkl(path)
        elif path.suffix == ".npz":
            np.load(path)["timesteps"]
        elif path.suffix == ".yml":
            yaml.safe_load(path.read_text())
        else:
            continue
        checked += 1
    return checked


@pytest.mark.parametrize(("writer", "at"), [("zip", 1), ("zip", 2), ("zip", 3), ("pkl", 1), ("pkl", 2), ("vec", 1),
                                            ("vec", 2)])  # fmt: skip
def test_a_kill_inside_any_save_leaves_every_file_loadable(tmp_path, writer, at):
    (tmp_path / "killer.py").write_text(KILLER)
    result = run_zoo(tmp_path, *TRAIN, KILL_WRITER=writer, KILL_AT=str(at))
    assert result.returncode == 137, result.stderr  # the kill happened inside a save
    assert check_every_file_loads(tmp_path / RUN) >= 2  # at least config.yml and args.yml


def test_kills_at_random_points_of_training_leave_every_file_loadable(tmp_path):
    rng = random.Random(0)
    for attempt in range(3):
        cwd = tmp_path / str(attempt)
        cwd.mkdir()
        process = subprocess.Popen([sys.executable, "-m", "zoo", *TRAIN[:6], "100000", *TRAIN[7:]], cwd=cwd,
                                   env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        first = cwd / RUN / "rl_model_100_steps.zip"
        deadline = time.time() + 120
        while time.time() < deadline and not first.is_file():
            time.sleep(0.2)
        time.sleep(rng.uniform(0.0, 3.0))  # saves every 100 steps: the kill lands among steps and saves
        process.kill()
        process.wait(timeout=60)
        assert check_every_file_loads(cwd / RUN) >= 4  # configs and at least one complete checkpoint


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("finished")
    result = run_zoo(cwd, *TRAIN)
    assert result.returncode == 0, result.stderr
    return cwd, cwd / RUN


def test_every_checkpoint_carries_the_buffer_and_statistics_of_its_own_step(finished):
    _, run = finished
    steps = sorted(int(p.name.split("_")[2]) for p in run.glob("rl_model_*_steps.zip"))
    assert steps == [100, 200, 300, 400]
    venv = make_vec_env("HazardPointMass-v0", n_envs=1)
    for step in steps:
        assert LSDPG.load(run / f"rl_model_{step}_steps.zip").num_timesteps == step
        # Written between steps (at the next rollout's start, or the end of training): a checkpoint of step N
        # holds the N transitions through its own step.
        assert load_from_pkl(run / f"rl_model_replay_buffer_{step}_steps.pkl").size() == step
        stats = VecNormalize.load(str(run / f"rl_model_vecnormalize_{step}_steps.pkl"), venv)
        assert stats.ret_rms.count == pytest.approx(step + 1e-4)  # one reward update per step


def test_resuming_a_checkpoint_continues_at_its_step_and_warns_when_a_companion_is_missing(finished):
    cwd, run = finished
    result = run_zoo(cwd, "train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "50", "--eval-freq", "-1",
                     "-v", "0", "-i", str(run / "rl_model_200_steps.zip"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "warning" not in result.stderr
    resumed = cwd / "logs" / "lsdpg" / "HazardPointMass-v0_2"
    assert LSDPG.load(resumed / "HazardPointMass-v0.zip").num_timesteps == 250
    (run / "rl_model_replay_buffer_300_steps.pkl").unlink()
    result = run_zoo(cwd, "train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "50", "--eval-freq", "-1",
                     "-v", "0", "-i", str(run / "rl_model_300_steps.zip"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "no rl_model_replay_buffer_300_steps.pkl beside it, so training resumes at step 300" in result.stderr


@pytest.mark.parametrize(("sig", "vec_env"), [(signal.SIGTERM, "dummy"), (signal.SIGINT, "subproc")])
def test_sigterm_and_a_terminal_ctrl_c_save_and_exit_cleanly(tmp_path, sig, vec_env):
    process = subprocess.Popen(
        [sys.executable, "-m", "zoo", "train", "--algo", "td3_nonoise", "--env", "Pendulum-v1", "-n", "1000000",
         "--n-envs", "2", "--vec-env", vec_env, "--eval-freq", "-1", "-v", "0"],
        cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=interruptible,
    )  # fmt: skip
    monitor = tmp_path / "logs" / "td3_nonoise" / "Pendulum-v1_1" / "0.monitor.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (not monitor.is_file() or len(monitor.read_text().splitlines()) < 3):
        time.sleep(0.5)
    os.killpg(process.pid, sig)  # the whole process group, as a terminal's Ctrl-C or a scheduler does
    out, err = process.communicate(timeout=120)
    assert process.returncode == 0, err
    assert "interrupted" in out and "Traceback" not in err
    assert (monitor.parent / "Pendulum-v1.zip").is_file()


NAN_WRAPPER = '''
import gymnasium as gym
import numpy as np

class NaNReward(gym.Wrapper):
    """The 30th step's reward is NaN."""
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps = getattr(self, "steps", 0) + 1
        return obs, (np.nan if self.steps == 30 else reward), terminated, truncated, info
'''


@pytest.mark.parametrize("algo", ["lsdpg", "td3_nonoise"])
def test_a_nan_reward_fails_in_one_line_naming_it_and_keeps_the_model_so_far(tmp_path, algo):
    (tmp_path / "nanwrap.py").write_text(NAN_WRAPPER)
    result = run_zoo(tmp_path, "train", "--algo", algo, "--env", "Pendulum-v1", "-n", "200", "--eval-freq", "-1",
                     "-v", "0", "--save-replay-buffer", "--hyperparams", "learning_starts:10",
                     "env_wrapper:nanwrap.NaNReward")  # fmt: skip
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert "training failed at step" in lines[0] and "nan" in lines[0].lower() and "reward" in lines[0]
    partial = tmp_path / "logs" / algo / "Pendulum-v1_1" / "Pendulum-v1.partial.zip"
    assert partial.is_file()
    assert load_from_pkl(partial.parent / "replay_buffer.partial.pkl").size() == 29  # the steps before the NaN
    if algo == "lsdpg":
        assert "non-finite reward at step 30, env 0" in lines[0]
        assert np.isfinite(np.concatenate([p.detach().ravel() for p in LSDPG.load(partial).policy.parameters()])).all()


def test_pickle_of_a_checkpoint_buffer_is_complete(finished):
    _, run = finished
    with (run / "replay_buffer.pkl").open("rb") as f:
        assert pickle.load(f).size() == 400


@pytest.mark.parametrize("cls", [LSDPG, TD3Lag])
@pytest.mark.parametrize(("field", "named"), [("observation", "observation"), ("reward", "reward"),
                                              ("cost", "info['cost']")])  # fmt: skip
def test_non_finite_transitions_are_refused_or_skipped_where_they_are_stored(cls, field, named):
    small = {"learning_starts": 5, "batch_size": 8, "policy_kwargs": {"net_arch": [8]}, "seed": 0}
    model = cls("MlpPolicy", NonFiniteAt(gym.make("HazardPointMass-v0"), field), **small)
    with pytest.raises(ValueError, match=re.escape(f"non-finite {named} at step 20, env 0: not stored")):
        model.learn(40)
    assert model.replay_buffer.size() == 19  # nothing after the refused step
    model = cls("MlpPolicy", NonFiniteAt(gym.make("HazardPointMass-v0"), field), nonfinite="skip", **small)
    model.learn(40)
    rows = model.replay_buffer.size()
    assert np.isfinite(model.replay_buffer.rewards[:rows]).all()
    assert np.isfinite(model.replay_buffer.next_observations[:rows]).all()
    assert model.nonfinite_skipped + rows == 40
    # A NaN observation ends its episode (the env is reset): the policy never acts on it, one step skipped.
    assert model.nonfinite_skipped == 1
    with pytest.raises(ValueError, match="nonfinite must be 'raise' or 'skip'"):
        cls("MlpPolicy", "HazardPointMass-v0", nonfinite="ignore")


def test_constant_action_dimensions_are_refused_at_construction():
    class Constant(gym.ActionWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.action_space = spaces.Box(np.array([-1, -1, 0.5], np.float32), np.array([1, 1, 0.5], np.float32))

        def action(self, action):
            return action[:2]

    for cls in (LSDPG, TD3Lag):
        with pytest.raises(ValueError, match=r"action dimension\(s\) \[2\] have low == high"):
            cls("MlpPolicy", Constant(gym.make("HazardPointMass-v0")))


class _RecordActions(gym.Wrapper):
    """Keeps every action the environment receives."""

    def __init__(self, env):
        super().__init__(env)
        self.received, self.resets = [], 0

    def reset(self, **kwargs):
        self.resets += 1
        return self.env.reset(**kwargs)

    def step(self, action):
        self.received.append(np.array(action, dtype=float))
        return self.env.step(action)


def _weights(model) -> np.ndarray:
    return np.concatenate([p.detach().ravel().numpy() for p in model.policy.parameters()])


@pytest.mark.parametrize("cls", [LSDPG, TD3Lag])
@pytest.mark.parametrize("field", ["observation", "reward", "cost"])
@pytest.mark.parametrize("nonfinite", ["raise", "skip"])
def test_non_finite_data_never_reaches_the_statistics_the_weights_or_the_env(cls, field, nonfinite):
    """Under VecNormalize, whose statistics are updated inside env.step before any check can run: after a
    non-finite step (refused or skipped) the statistics, the weights and λ are finite and no non-finite
    action was executed; a skipped NaN observation reset its environment."""
    recorded = _RecordActions(NonFiniteAt(gym.make("HazardPointMass-v0"), field))
    env = VecNormalize(make_vec_env(lambda: recorded, n_envs=1), gamma=0.99)
    small = {"learning_starts": 5, "batch_size": 8, "policy_kwargs": {"net_arch": [8]}, "seed": 0}
    model = cls("MlpPolicy", env, nonfinite=nonfinite, **small)
    if nonfinite == "raise":
        with pytest.raises(ValueError, match="non-finite"):
            model.learn(40)
    else:
        model.learn(40)
        assert model.nonfinite_skipped == 1
    statistics = [env.obs_rms.mean, env.obs_rms.var, env.ret_rms.mean, env.ret_rms.var, env.returns]
    assert all(np.isfinite(s).all() for s in statistics)
    assert np.isfinite(_weights(model)).all()
    assert np.isfinite(np.stack(recorded.received)).all()
    if isinstance(model, TD3Lag):
        assert np.isfinite(model.lagrange.value)
    if nonfinite == "skip":
        assert len(recorded.received) == 40
        assert np.isfinite(model.replay_buffer.observations[: model.replay_buffer.size()]).all()
        # 40 steps are inside one episode; the NaN observation (step 20) reset the env once more
        assert recorded.resets == (2 if field == "observation" else 1)


SLOW_WRAPPER = '''
import time
import gymnasium as gym

class SlowSecond(gym.Wrapper):
    """Every step of the environment whose first observation is odd-seeded takes 50 ms: one slow worker."""
    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.slow = getattr(self, "slow", kwargs.get("seed", 0) is not None and kwargs.get("seed", 0) % 2 == 1)
        return out
    def step(self, action):
        if getattr(self, "slow", False):
            time.sleep(0.05)
        return self.env.step(action)
'''


def _start_subprocess_run(cwd: Path) -> subprocess.Popen:
    (cwd / "slowwrap.py").write_text(SLOW_WRAPPER)
    return subprocess.Popen(
        [sys.executable, "-m", "zoo", "train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "1000000",
         "--n-envs", "2", "--vec-env", "subproc", "--eval-freq", "-1", "-v", "0", "--save-replay-buffer",
         "--hyperparams", "policy_kwargs:{net_arch: [16]}", "env_wrapper:slowwrap.SlowSecond"],
        cwd=cwd, env={**ENV, "PYTHONPATH": str(cwd)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=interruptible,
    )  # fmt: skip


def _wait_for_episodes(monitor: Path, rows: int = 3, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline and (not monitor.is_file() or len(monitor.read_text().splitlines()) < rows):
        time.sleep(0.2)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_a_subprocess_run_with_a_slow_worker_between_steps(tmp_path, sig):
    """The signal is honoured between steps: the run exits within 30 s, its files load, the number of
    updates matches the actor's optimiser steps (no update cut in half), and status.yml says interrupted."""
    process = _start_subprocess_run(tmp_path)
    run = tmp_path / "logs" / "lsdpg" / "Pendulum-v1_1"
    _wait_for_episodes(run / "0.monitor.csv")
    sent = time.time()
    os.killpg(process.pid, sig) if sig == signal.SIGINT else process.send_signal(sig)
    out, err = process.communicate(timeout=60)
    assert time.time() - sent < 30
    assert process.returncode == 0, err
    assert "Traceback" not in err and "interrupted at" in out
    status = yaml.safe_load((run / "status.yml").read_text())
    assert status["state"] == "interrupted" and 0 < status["steps"] < 1_000_000
    model = LSDPG.load(run / "Pendulum-v1.zip")
    assert model.num_timesteps == status["steps"]
    steps = model.actor.optimizer.state_dict()["state"][0]["step"]
    assert int(steps) == model._n_updates // model.policy_delay
    assert load_from_pkl(run / "replay_buffer.pkl").size() > 0


def test_a_second_signal_stops_at_once_and_keeps_the_files_written(tmp_path):
    process = _start_subprocess_run(tmp_path)
    run = tmp_path / "logs" / "lsdpg" / "Pendulum-v1_1"
    _wait_for_episodes(run / "0.monitor.csv")
    process.send_signal(signal.SIGTERM)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode in (0, 143), err  # the first may already have finished saving
    assert "Traceback" not in err
    assert yaml.safe_load((run / "status.yml").read_text())["state"] == "interrupted"


def test_a_killed_runs_status_says_the_last_checkpoints_step(tmp_path):
    """kill -9 during training: status.yml reads ``running`` with a step at least the last checkpoint's (it
    is rewritten after every checkpoint), and ``enjoy``'s wording says the run did not finish."""
    from zoo.stopping import describe_status

    process = subprocess.Popen(
        [sys.executable, "-m", "zoo", "train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "1000000",
         "--save-freq", "200", "--eval-freq", "-1", "-v", "0", "--hyperparams", "policy_kwargs:{net_arch: [16]}"],
        cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    run = tmp_path / "logs" / "lsdpg" / "Pendulum-v1_1"
    deadline = time.time() + 120
    while time.time() < deadline and not (run / "rl_model_400_steps.zip").is_file():
        time.sleep(0.1)
    process.kill()
    process.wait(timeout=30)
    checkpoints = [int(path.name.split("_")[2]) for path in run.glob("rl_model_*_steps.zip")]
    assert max(checkpoints) >= 400
    status = yaml.safe_load((run / "status.yml").read_text())
    assert status["state"] == "running" and status["steps"] >= max(checkpoints) and "updated" in status
    assert describe_status(run).startswith(f"running, or killed: not finished (last written at step {status['steps']}")


SLOW_MAKE = """
import pathlib, time
import gymnasium as gym

class SlowToMake(gym.Wrapper):
    \"\"\"The zoo's two probes are made at once; the training environment takes a minute.\"\"\"
    def __init__(self, **kwargs):
        count = pathlib.Path("made")
        made = int(count.read_text()) if count.exists() else 0
        count.write_text(str(made + 1))
        if made >= 2:
            pathlib.Path("making").touch()
            time.sleep(60)
        super().__init__(gym.make("Pendulum-v1"))

gym.register("SlowToMake-v0", entry_point="slowmake:SlowToMake")
"""


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupt_before_training_exits_cleanly_and_leaves_no_folder(tmp_path, sig, code):
    """Ctrl-C or SIGTERM while the environments are being made (a task of the working folder, named with
    --gym-packages): exit 130 / 143, one line and no traceback, no run folder."""
    (tmp_path / "slowmake.py").write_text(SLOW_MAKE)
    (tmp_path / "conf.yml").write_text("SlowToMake-v0:\n  n_timesteps: 100\n")
    process = subprocess.Popen(
        [sys.executable, "-m", "zoo", "train", "--algo", "td3_nonoise", "--env", "SlowToMake-v0", "--conf",
         "conf.yml", "--eval-freq", "-1", "--gym-packages", "slowmake"],
        cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=interruptible,
    )  # fmt: skip
    deadline = time.time() + 300  # a loaded machine (the suite's other workers) can take minutes to start it
    while time.time() < deadline and not (tmp_path / "making").exists():
        time.sleep(0.05)
    assert (tmp_path / "making").exists(), "the run never reached its training environment"
    process.send_signal(sig)
    _, err = process.communicate(timeout=60)
    assert process.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "logs" / "td3_nonoise").exists() or not any((tmp_path / "logs" / "td3_nonoise").iterdir())


SUBPROC_TASK = """
import gymnasium as gym
gym.register("LocalPendulum-v0", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv",
             max_episode_steps=50)
"""


def test_gym_packages_reach_subprocess_workers(tmp_path):
    """A task registered by a module of the working folder, trained with SubprocVecEnv workers through the
    console script (no PYTHONPATH): the workers import it too."""
    (tmp_path / "localtask.py").write_text(SUBPROC_TASK)
    (tmp_path / "conf.yml").write_text("LocalPendulum-v0:\n  n_timesteps: 200\n  learning_starts: 50\n")
    console = Path(sys.executable).with_name("lipsafe-zoo")
    result = subprocess.run(
        [str(console), "train", "--algo", "lsdpg", "--env", "LocalPendulum-v0", "--conf", "conf.yml", "--n-envs",
         "2", "--vec-env", "subproc", "--eval-freq", "-1", "-v", "0", "--gym-packages", "localtask",
         "--hyperparams", "policy_kwargs:{net_arch: [16]}"],
        cwd=tmp_path, env={k: v for k, v in ENV.items() if k != "PYTHONPATH"}, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    run = tmp_path / "logs" / "lsdpg" / "LocalPendulum-v0_1"
    assert LSDPG.load(run / "LocalPendulum-v0.zip").num_timesteps == 200
    assert yaml.safe_load((run / "status.yml").read_text())["state"] == "finished"
    # gymnasium's module:Env-v0 spelling imports the module the same way
    result = subprocess.run(
        [str(console), "train", "--algo", "lsdpg", "--env", "localtask:LocalPendulum-v0", "--conf", "conf.yml",
         "--eval-freq", "-1", "-v", "0", "--hyperparams", "policy_kwargs:{net_arch: [16]}"],
        cwd=tmp_path, env={k: v for k, v in ENV.items() if k != "PYTHONPATH"}, capture_output=True, text=True,
        timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "logs" / "lsdpg" / "LocalPendulum-v0_2" / "LocalPendulum-v0.zip").is_file()


@pytest.mark.parametrize("companion", ["rl_model_replay_buffer_100_steps.pkl", "rl_model_vecnormalize_100_steps.pkl"])
def test_a_truncated_companion_of_a_checkpoint_is_one_line_exit_2_and_no_folder(finished, tmp_path, companion):
    _, run = finished
    copy = tmp_path / "run"
    copy.mkdir()
    for path in run.glob("rl_model_*100_steps*"):
        (copy / path.name).write_bytes(path.read_bytes())
    torn = copy / companion
    torn.write_bytes(torn.read_bytes()[: torn.stat().st_size // 2])
    result = run_zoo(tmp_path, "train", "--algo", "lsdpg", "--env", "HazardPointMass-v0", "-n", "50", "--eval-freq",
                     "-1", "-v", "0", "--hyperparams", "normalize:true",
                     "-i", str(copy / "rl_model_100_steps.zip"))  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = [
        line
        for line in result.stderr.strip().splitlines()
        if "DeprecationWarning" not in line and not line.startswith("  logger.")
    ]  # fmt: skip  (gymnasium's notice that a v1 exists)
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert f"cannot read the {'replay buffer' if 'buffer' in companion else 'normalisation statistics'}" in lines[0]
    assert companion in lines[0]
    assert not (tmp_path / "logs" / "lsdpg").exists() or not any((tmp_path / "logs" / "lsdpg").iterdir())


@pytest.mark.parametrize(("hyperparams", "message"), [
    (["normalize:{norm_obs: true, clip_ob: 5}"],
     "normalize: unknown VecNormalize argument 'clip_ob'; did you mean 'clip_obs'?"),
    (["initial_policy:builtins:print", "learning_starts:10"],
     "initial_policy returned None; return a batch of actions of shape (1, 1) (initial_policy: 'builtins:print'"),
])  # fmt: skip
def test_a_bad_normalize_key_or_controller_is_one_line_exit_2_and_no_folder(tmp_path, hyperparams, message):
    result = run_zoo(tmp_path, "train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "50", "--eval-freq", "-1",
                     "-v", "0", "--hyperparams", *hyperparams)  # fmt: skip
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "logs" / "lsdpg").exists() or not any((tmp_path / "logs" / "lsdpg").iterdir())


RESUMES = {  # (algorithm, task, its hyperparameters, total steps, checkpoint): checkpoints inside an episode
    "lsdpg": ("Pendulum-v1", [], 600, 300),
    "td3lag": ("Pendulum-v1", [], 600, 300),
    "safe_lsdpg": ("CliffEdge-v0", ["certificate:{margin: env, replay: true}", "learning_starts:100"], 600, 250),
}


@pytest.mark.parametrize("algo", sorted(RESUMES))
def test_a_run_resumed_from_its_checkpoint_is_the_straight_run(tmp_path, algo):
    """A checkpoint inside an episode, the environments' own random resets, then ``-i`` for the rest: the
    parameters and the replay buffer equal those of one straight run bit for bit (buffer, optimisers, update
    count and random-number states restored, each environment's episode in progress rebuilt from its reset
    generator and its actions, the neighbour index as it was; SafeLSDPG's margin certificate with its
    controller restored by import path)."""
    from stable_baselines3.common.save_util import load_from_pkl

    env_id, extra, total, checkpoint = RESUMES[algo]
    common = ["--algo", algo, "--env", env_id, "--eval-freq", "-1", "-v", "0", "--save-replay-buffer",
              "--hyperparams", "learning_starts:50", "batch_size:32", "policy_kwargs:{net_arch: [16]}",
              *extra]  # fmt: skip
    straight = run_zoo(tmp_path, "train", *common, "-n", str(total), "--seed", "3", "--save-freq", str(checkpoint))
    assert straight.returncode == 0, straight.stderr
    first = tmp_path / "logs" / algo / f"{env_id}_1"
    resumed = run_zoo(tmp_path, "train", *common, "-n", str(total - checkpoint), "--seed", "99", "-i",
                      str(first / f"rl_model_{checkpoint}_steps.zip"))  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert "warning" not in resumed.stderr, resumed.stderr
    second = tmp_path / "logs" / algo / f"{env_id}_2"
    cls = {"lsdpg": LSDPG, "td3lag": TD3Lag, "safe_lsdpg": SafeLSDPG}[algo]
    a, b = cls.load(first / f"{env_id}.zip"), cls.load(second / f"{env_id}.zip")
    assert a.num_timesteps == b.num_timesteps == total and a._n_updates == b._n_updates > 0
    for (name, x), (_, y) in zip(a.policy.state_dict().items(), b.policy.state_dict().items(), strict=True):
        assert th.equal(x, y), name
    rows_a, rows_b = (load_from_pkl(run / "replay_buffer.pkl") for run in (first, second))
    np.testing.assert_array_equal(rows_a.observations, rows_b.observations)
    np.testing.assert_array_equal(rows_a.actions, rows_b.actions)


def test_a_resume_whose_episode_cannot_be_rebuilt_says_so(tmp_path):
    """An environment drawing from a generator of its own (here: Python's, reseeded by the environment at
    construction) cannot be put back into its episode: the resume warns once and starts new episodes."""
    (tmp_path / "ownrng.py").write_text(OWN_RNG)
    common = ["--algo", "lsdpg", "--env", "Pendulum-v1", "--eval-freq", "-1", "-v", "0", "--save-replay-buffer",
              "--hyperparams", "learning_starts:50", "batch_size:32", "env_wrapper:ownrng.OwnStart"]  # fmt: skip
    env = {"PYTHONPATH": str(tmp_path)}
    assert run_zoo(tmp_path, "train", *common, "-n", "300", "--save-freq", "250", **env).returncode == 0
    checkpoint = tmp_path / "logs" / "lsdpg" / "Pendulum-v1_1" / "rl_model_250_steps.zip"
    resumed = run_zoo(tmp_path, "train", *common, "-n", "50", "-i", str(checkpoint), **env)
    assert resumed.returncode == 0, resumed.stderr
    warnings = [line for line in resumed.stderr.splitlines() if line.startswith("warning")]
    assert len(warnings) == 1 and "rebuilt episodes differ" in warnings[0] and "new episodes" in warnings[0]


OWN_RNG = '''
import random
import gymnasium as gym
import numpy as np

class OwnStart(gym.Wrapper):
    """Starts each episode at an angle drawn from a generator the zoo cannot reach."""
    def __init__(self, env):
        super().__init__(env)
        self.rng = random.Random()
    def reset(self, *, seed=None, options=None):
        _, info = self.env.reset(seed=seed, options=options)
        theta = self.rng.uniform(-3.0, 3.0)
        self.env.unwrapped.state = np.array([theta, 0.0])
        return np.array([np.cos(theta), np.sin(theta), 0.0], dtype=np.float32), info
'''


def test_non_finite_injector_refuses_unknown_fields_and_hits_its_step_only():
    with pytest.raises(ValueError, match="field must be one of"):
        NonFiniteAt(gym.make("HazardPointMass-v0"), "action")
    env = NonFiniteAt(gym.make("HazardPointMass-v0"), "cost", step=2)
    env.reset(seed=0)
    costs = [env.step(np.zeros(2))[4]["cost"] for _ in range(3)]
    assert np.isfinite(costs[0]) and np.isnan(costs[1]) and np.isfinite(costs[2])
