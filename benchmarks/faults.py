"""The fault matrix, run as an operator would and written to ``benchmarks/results/faults.md``.

    python benchmarks/faults.py --interrupts 20 --kills 10

1. Interrupts: ``--interrupts`` subprocess-env LSDPG runs (2 workers, one 50 ms slower per step), each sent
   SIGINT to its process group or SIGTERM to the main process at a random moment of training; each must
   exit within 30 s, leave loadable files and ``status.yml`` saying ``interrupted``.
2. Non-finite data: a NaN observation, an infinite reward and a NaN cost at step 20, under
   ``nonfinite="raise"`` and ``"skip"``, through ``VecNormalize``, for LSDPG and TD3-Lag: finite weights,
   statistics and λ after, and no non-finite action executed.
3. User errors: a truncated replay buffer / VecNormalize pickle beside a checkpoint (``-i``), an unknown
   ``normalize:`` key, ``initial_policy: builtins:print``: exit 2, one line, no traceback, no run folder.
4. Hostile configs: ``callback: subprocess:call``, ``env_wrapper: os:system``, SB3's pickle loader and
   ``gymnasium:make`` with a module id of the working folder, in a ``--conf`` file: nothing runs, exit 2.
5. Kills: ``--kills`` runs killed with SIGKILL at a random moment: every file left loads, and ``status.yml``
   reads ``running`` at a step no earlier than the last checkpoint's.
6. Interrupts before training (SIGINT and SIGTERM while the environments are being made): exit 130 / 143,
   one line, no run folder.
7. Subprocess workers with a task of the working folder (``--gym-packages``, the console script): finishes.
"""

from __future__ import annotations

import argparse
import os
import pickle
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import yaml

from lipsafe.envs import NonFiniteAt

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(ROOT)}
SLOW = '''
import time
import gymnasium as gym

class SlowOdd(gym.Wrapper):
    """The environment seeded with an odd seed is 50 ms slower per step: one slow worker."""
    def reset(self, **kwargs):
        if not hasattr(self, "slow"):
            self.slow = kwargs.get("seed") is not None and kwargs["seed"] % 2 == 1
        return self.env.reset(**kwargs)
    def step(self, action):
        if self.slow:
            time.sleep(0.05)
        return self.env.step(action)
'''


class _Payload:
    """Unpickled, it writes ``pwned`` in the working folder: what a hostile pickle does."""

    def __reduce__(self):
        return (exec, ("open('pwned', 'w').close()",))


EVIL_PICKLE = pickle.dumps(_Payload())


def zoo(cwd: Path, *args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "zoo", *args], cwd=cwd, env={**ENV, "PYTHONPATH": f"{ROOT}:{cwd}"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)  # fmt: skip


def section(title: str, passed: int, total: int, criteria: str, columns: list[str], rows: list[str]) -> list[str]:
    """A fault kind's lines: its count of passes with what a pass means, then its table."""
    return [f"**{title}: {passed} of {total} passed** ({criteria}).", "", "| " + " | ".join(columns) + " |",
            "|" + "---|" * len(columns), *rows]  # fmt: skip


def row(*cells: object, ok: bool) -> str:
    return "| " + " | ".join(map(str, cells)) + f" | {'pass' if ok else 'FAIL'} |"


def interrupts(n: int, rng: random.Random) -> list[str]:
    from stable_baselines3.common.save_util import load_from_pkl

    from lipsafe import LSDPG

    rows, passed = [], 0
    for trial in range(n):
        cwd = Path(tempfile.mkdtemp(prefix="faults_"))
        (cwd / "slowwrap.py").write_text(SLOW)
        sig = signal.SIGINT if trial % 2 == 0 else signal.SIGTERM
        process = zoo(cwd, "train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "1000000", "--n-envs", "2",
                      "--vec-env", "subproc", "--eval-freq", "-1", "-v", "0", "--save-replay-buffer",
                      "--seed", str(trial), "--hyperparams", "policy_kwargs:{net_arch: [16]}",
                      "env_wrapper:slowwrap.SlowOdd", start_new_session=True,
                      preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
        run = cwd / "logs" / "lsdpg" / "Pendulum-v1_1"
        deadline = time.time() + 120
        while time.time() < deadline and not (run / "0.monitor.csv").is_file():
            time.sleep(0.2)
        time.sleep(rng.uniform(1.0, 8.0))
        sent = time.time()
        if sig == signal.SIGINT:
            os.killpg(process.pid, sig)
        else:
            process.send_signal(sig)
        try:
            _, err = process.communicate(timeout=60)
            seconds = time.time() - sent
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
            seconds = float("inf")
        status = yaml.safe_load((run / "status.yml").read_text()) if (run / "status.yml").is_file() else {}
        try:
            model = LSDPG.load(run / "Pendulum-v1.zip")
            loads = model.num_timesteps == status.get("steps") and load_from_pkl(run / "replay_buffer.pkl").size() > 0
        except Exception:
            loads = False
        ok = seconds < 30 and process.returncode == 0 and loads and status.get("state") == "interrupted"
        ok = ok and "Traceback" not in err
        passed += ok
        rows.append(row(trial, signal.Signals(sig).name, f"{seconds:.1f}", process.returncode,
                        f"{status.get('state')} at {status.get('steps')}", loads, ok=ok))  # fmt: skip
    return section("Interrupts", passed, n, "exit within 30 s, exit 0, files load, status interrupted",
                   ["run", "signal", "seconds to exit", "exit code", "status.yml", "files load", "verdict"], rows)


class Recorded(gym.Wrapper):
    """Keeps every action the learner sent."""

    def __init__(self, env):
        super().__init__(env)
        self.received = []

    def step(self, action):
        self.received.append(np.array(action, dtype=float))
        return self.env.step(action)


def nonfinite() -> list[str]:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from lipsafe import LSDPG, SafetyMetricsCallback, TD3Lag

    rows, passed, total = [], 0, 0
    for cls in (LSDPG, TD3Lag):
        for field in ("observation", "reward", "cost"):
            for mode in ("raise", "skip"):
                wrapped = Recorded(NonFiniteAt(gym.make("HazardPointMass-v0"), field))
                env = VecNormalize(make_vec_env(lambda w=wrapped: w, n_envs=1))
                model = cls("MlpPolicy", env, nonfinite=mode, learning_starts=5, batch_size=8,
                            policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
                metrics = SafetyMetricsCallback(csv_path=False)
                try:
                    model.learn(40, callback=metrics)
                    outcome = f"skipped {model.nonfinite_skipped}"
                except ValueError as error:
                    outcome = "refused: " + str(error).split(":")[0]
                weights = np.concatenate([p.detach().ravel().numpy() for p in model.policy.parameters()])
                statistics = [env.obs_rms.mean, env.obs_rms.var, env.ret_rms.var, env.returns]
                finite = bool(np.isfinite(weights).all() and all(np.isfinite(s).all() for s in statistics))
                if isinstance(model, TD3Lag):
                    finite = finite and bool(np.isfinite(model.lagrange.value))
                actions = bool(np.isfinite(np.stack(wrapped.received)).all())
                summary = metrics.summary()
                counted = summary["nonfinite_costs"] + summary["nonfinite_rewards"]
                sums = all(np.isfinite(summary[key]) for key in ("cumulative_cost", "cost_rate"))
                ok = finite and actions and sums and counted == (field != "observation")
                passed, total = passed + ok, total + 1
                rows.append(row(cls.__name__, field, mode, outcome, finite, actions, counted, sums, ok=ok))
    window = lambda_window()
    passed, total = passed + window[0], total + 1
    columns = ["learner", "non-finite", "nonfinite=", "outcome", "weights, statistics, λ finite",
               "executed actions finite", "counted by the safety metrics", "their sums finite", "verdict"]  # fmt: skip
    criteria = "through VecNormalize; the safety metrics count the poisoned value and keep their sums finite"
    return [*section("Non-finite data", passed, total, criteria, columns, rows), "", window[1]]


class FiveSteps(gym.Env):
    """Episodes of five steps costing 1 each; the fifth step of the environment's life costs NaN."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.steps = self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.steps, self.t = self.steps + 1, self.t + 1
        return np.zeros(1, np.float32), 0.0, self.t == 5, False, {"cost": float("nan") if self.steps == 5 else 1.0}


def lambda_window() -> tuple[bool, str]:
    """A skipped terminal step still closes its episode in TD3-Lag's λ window (4 and 5, not one merged 9)."""
    from lipsafe import TD3Lag

    model = TD3Lag("MlpPolicy", FiveSteps(), nonfinite="skip", cost_limit=1.0, learning_starts=20, batch_size=8,
                   policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
    model.learn(10)
    finished = list(model.episode_costs.finished)
    ok = finished == [4.0, 5.0]
    return ok, (f"λ's window after a skipped terminal step (episodes of cost 4 + a NaN step, then 5): {finished} — "
                f"{'pass' if ok else 'FAIL'}")


def user_errors() -> list[str]:
    rows, passed = [], 0
    cwd = Path(tempfile.mkdtemp(prefix="faults_"))
    base = ["train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "60", "--eval-freq", "-1", "-v", "0"]
    done = zoo(cwd, *base, "--save-freq", "30", "--save-replay-buffer", "--hyperparams", "learning_starts:10",
               "normalize:true")  # fmt: skip
    done.communicate(timeout=300)
    run = cwd / "logs" / "lsdpg" / "Pendulum-v1_1"
    hostile = cwd / "hostile"
    hostile.mkdir()
    (hostile / "callback.yml").write_text("Pendulum-v1:\n  n_timesteps: 50\n  callback:\n"
                                          "    - subprocess:call: {args: 'touch pwned', shell: true}\n")
    (hostile / "wrapper.yml").write_text("Pendulum-v1:\n  n_timesteps: 50\n  env_wrapper: os:system\n")
    (hostile / "pickle.yml").write_text("Pendulum-v1:\n  n_timesteps: 50\n  callback:\n    - "
                                        "stable_baselines3.common.save_util:load_from_pkl: {path: evil.pkl}\n")
    (hostile / "make.yml").write_text("Pendulum-v1:\n  n_timesteps: 50\n  callback:\n"
                                      "    - gymnasium:make: {id: 'evilmod:Evil-v0'}\n")
    cases = []
    for companion in ("rl_model_replay_buffer_30_steps.pkl", "rl_model_vecnormalize_30_steps.pkl"):
        folder = cwd / f"torn_{companion[:-4]}"
        folder.mkdir()
        for path in run.glob("rl_model_*30_steps*"):
            data = path.read_bytes()
            (folder / path.name).write_bytes(data[: len(data) // 2] if path.name == companion else data)
        cases.append((f"truncated {companion} beside -i", [*base, "--hyperparams", "normalize:true", "-i",
                                                          str(folder / "rl_model_30_steps.zip")]))  # fmt: skip
    cases.append(("unknown normalize: key", [*base, "--hyperparams", "normalize:{clip_ob: 5}"]))
    cases.append(("initial_policy: builtins:print", [*base, "--hyperparams", "initial_policy:builtins:print",
                                                     "learning_starts:10"]))  # fmt: skip
    for name in ("callback", "wrapper", "pickle", "make"):
        cases.append((f"hostile {name} config", [*base, "--conf", str(hostile / f"{name}.yml")]))
    for label, args in cases:
        scratch = Path(tempfile.mkdtemp(prefix="faults_"))
        (scratch / "evil.pkl").write_bytes(EVIL_PICKLE)  # either would write `pwned` if it ran
        (scratch / "evilmod.py").write_text("import pathlib\npathlib.Path('pwned').touch()\n")
        process = zoo(scratch, *args)
        _, err = process.communicate(timeout=300)
        lines = [line for line in err.strip().splitlines() if "Warning" not in line and not line.startswith("  ")]
        folder = scratch / "logs" / "lsdpg"
        no_folder = not folder.exists() or not any(folder.iterdir())
        no_file = not (scratch / "pwned").exists()
        ok = process.returncode == 2 and len(lines) == 1 and "Traceback" not in err and no_folder and no_file
        passed += ok
        rows.append(row(label, process.returncode, lines[-1] if lines else "", no_folder, no_file, ok=ok))
    return section("User errors and hostile configs", passed, len(cases),
                   "exit 2, one line, no traceback, no run folder, no file created",
                   ["case", "exit", "the line", "no run folder", "no file created", "verdict"], rows)  # fmt: skip


def _loads(path: Path) -> bool:
    from stable_baselines3.common.save_util import load_from_pkl

    from lipsafe import LSDPG

    try:
        if path.suffix == ".zip":
            LSDPG.load(path)
        elif path.suffix == ".pkl":
            load_from_pkl(path) if "rng" not in path.name else pickle.loads(path.read_bytes())
        elif path.suffix == ".yml":
            yaml.safe_load(path.read_text())
        return True
    except Exception:
        return False


def kills(n: int, rng: random.Random) -> list[str]:
    """SIGKILL at a random moment of a checkpointing run: every file loads, status.yml says how far it got."""
    from zoo.stopping import describe_status

    rows, passed = [], 0
    for trial in range(n):
        cwd = Path(tempfile.mkdtemp(prefix="faults_"))
        process = zoo(cwd, "train", "--algo", "lsdpg", "--env", "Pendulum-v1", "-n", "1000000", "--save-freq", "100",
                      "--eval-freq", "-1", "-v", "0", "--save-replay-buffer", "--seed", str(trial),
                      "--hyperparams", "policy_kwargs:{net_arch: [16]}")  # fmt: skip
        run = cwd / "logs" / "lsdpg" / "Pendulum-v1_1"
        deadline = time.time() + 120
        while time.time() < deadline and not (run / "rl_model_100_steps.zip").is_file():
            time.sleep(0.1)
        time.sleep(rng.uniform(0.5, 6.0))
        process.kill()
        process.communicate()
        files = [p for p in run.rglob("*") if p.is_file() and not p.name.startswith(".")]
        loadable = sum(_loads(p) for p in files)
        steps = [int(p.name.split("_")[2]) for p in run.glob("rl_model_*_steps.zip")]
        status = yaml.safe_load((run / "status.yml").read_text())
        ok = loadable == len(files) and status["state"] == "running" and status["steps"] >= max(steps, default=0)
        passed += ok
        rows.append(row(trial, f"{loadable} of {len(files)}", max(steps, default=0), describe_status(run), ok=ok))
    return section("Kills", passed, n, "SIGKILL at a random moment: every file loads, status.yml at or past the "
                   "last checkpoint", ["run", "files that load", "last checkpoint", "status", "verdict"], rows)


SLOW_MAKE = """
import pathlib, time
import gymnasium as gym

class SlowToMake(gym.Wrapper):
    def __init__(self, **kwargs):
        count = pathlib.Path("made")
        made = int(count.read_text()) if count.exists() else 0
        count.write_text(str(made + 1))
        if made >= 2:  # the zoo's two probes are made at once; the training environment takes a minute
            pathlib.Path("making").touch()
            time.sleep(60)
        super().__init__(gym.make("Pendulum-v1"))

gym.register("SlowToMake-v0", entry_point="slowmake:SlowToMake")
"""


def before_training() -> list[str]:
    rows, passed = [], 0
    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        cwd = Path(tempfile.mkdtemp(prefix="faults_"))
        (cwd / "slowmake.py").write_text(SLOW_MAKE)
        (cwd / "conf.yml").write_text("SlowToMake-v0:\n  n_timesteps: 100\n")
        process = zoo(cwd, "train", "--algo", "td3_nonoise", "--env", "SlowToMake-v0", "--conf", "conf.yml",
                      "--eval-freq", "-1", "--gym-packages", "slowmake")  # fmt: skip
        deadline = time.time() + 120
        while time.time() < deadline and not (cwd / "making").exists():
            time.sleep(0.05)
        process.send_signal(sig)
        _, err = process.communicate(timeout=60)
        folder = cwd / "logs" / "td3_nonoise"
        no_folder = not folder.exists() or not any(folder.iterdir())
        lines = err.strip().splitlines()
        ok = process.returncode == code and len(lines) == 1 and "Traceback" not in err and no_folder
        passed += ok
        rows.append(row(signal.Signals(sig).name, process.returncode, lines[-1] if lines else "", no_folder, ok=ok))
    return section("Interrupts before training", passed, 2, "while the environments are made: exit 130 / 143, one "
                   "line, no traceback, no run folder", ["signal", "exit", "the line", "no run folder", "verdict"],
                   rows)  # fmt: skip


def subprocess_task() -> list[str]:
    cwd = Path(tempfile.mkdtemp(prefix="faults_"))
    (cwd / "localtask.py").write_text('import gymnasium as gym\ngym.register("LocalPendulum-v0", '
                                      'entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv", '
                                      'max_episode_steps=50)\n')  # fmt: skip
    (cwd / "conf.yml").write_text("LocalPendulum-v0:\n  n_timesteps: 200\n  learning_starts: 50\n")
    console = Path(sys.executable).with_name("lipsafe-zoo")
    env = {k: v for k, v in ENV.items() if k != "PYTHONPATH"}  # as a user runs it: the package installed
    result = subprocess.run([str(console), "train", "--algo", "lsdpg", "--env", "LocalPendulum-v0", "--conf",
                             "conf.yml", "--n-envs", "2", "--vec-env", "subproc", "--eval-freq", "-1", "-v", "0",
                             "--gym-packages", "localtask"], cwd=cwd, env=env, capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    status = cwd / "logs" / "lsdpg" / "LocalPendulum-v0_1" / "status.yml"
    state = yaml.safe_load(status.read_text())["state"] if status.is_file() else None
    ok = result.returncode == 0 and state == "finished" and "Traceback" not in result.stderr
    return section("Subprocess workers with a task of the working folder", int(ok), 1, "`lipsafe-zoo` console "
                   "script, `--gym-packages`, `--vec-env subproc`, 2 workers", ["exit", "status", "verdict"],
                   [row(result.returncode, state, ok=ok)])  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interrupts", type=int, default=20)
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "faults.md"))
    args = parser.parse_args()
    from zoo.provenance import git_commit

    commit = git_commit()  # the code that runs (read before, not after: commits may land meanwhile)
    rng = random.Random(args.seed)
    sections = [user_errors(), nonfinite(), interrupts(args.interrupts, rng), kills(args.kills, rng),
                before_training(), subprocess_task()]
    text = [f"# Fault matrix, commit {commit}", "",
            f"`python benchmarks/faults.py --interrupts {args.interrupts} --kills {args.kills}` on this project's "
            "2-core CPU machine.", ""]
    for section in sections:
        text += [*section, ""]
    Path(args.out).write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
