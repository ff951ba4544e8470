"""The fault matrix of issue 35, run as an operator would and written to ``benchmarks/results/faults.md``.

    python benchmarks/faults.py --interrupts 20

1. Interrupts: ``--interrupts`` subprocess-env LSDPG runs (2 workers, one 50 ms slower per step), each sent
   SIGINT to its process group or SIGTERM to the main process at a random moment of training; each must
   exit within 30 s, leave loadable files and ``status.yml`` saying ``interrupted``.
2. Non-finite data: a NaN observation, an infinite reward and a NaN cost at step 20, under
   ``nonfinite="raise"`` and ``"skip"``, through ``VecNormalize``, for LSDPG and TD3-Lag: finite weights,
   statistics and λ after, and no non-finite action executed.
3. User errors: a truncated replay buffer / VecNormalize pickle beside a checkpoint (``-i``), an unknown
   ``normalize:`` key, ``initial_policy: builtins:print``: exit 2, one line, no traceback, no run folder.
4. Hostile configs: ``callback: subprocess:call`` and ``env_wrapper: os:system`` in a ``--conf`` file
   create no file without ``--trust-config``.
"""

from __future__ import annotations

import argparse
import os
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


def zoo(cwd: Path, *args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "zoo", *args], cwd=cwd, env={**ENV, "PYTHONPATH": f"{ROOT}:{cwd}"},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)  # fmt: skip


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
        rows.append(f"| {trial} | {signal.Signals(sig).name} | {seconds:.1f} | {process.returncode} | "
                    f"{status.get('state')} at {status.get('steps')} | {loads} | {'pass' if ok else 'FAIL'} |")
    return [f"**Interrupts: {passed} of {n} passed** (exit within 30 s, exit 0, files load, status interrupted).", "",
            "| run | signal | seconds to exit | exit code | status.yml | files load | verdict |",
            "|---|---|---|---|---|---|---|", *rows]  # fmt: skip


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

    from lipsafe import LSDPG, TD3Lag

    rows, passed, total = [], 0, 0
    for cls in (LSDPG, TD3Lag):
        for field in ("observation", "reward", "cost"):
            for mode in ("raise", "skip"):
                wrapped = Recorded(NonFiniteAt(gym.make("HazardPointMass-v0"), field))
                env = VecNormalize(make_vec_env(lambda w=wrapped: w, n_envs=1))
                model = cls("MlpPolicy", env, nonfinite=mode, learning_starts=5, batch_size=8,
                            policy_kwargs={"net_arch": [8]}, seed=0)  # fmt: skip
                try:
                    model.learn(40)
                    outcome = f"skipped {model.nonfinite_skipped}"
                except ValueError as error:
                    outcome = "refused: " + str(error).split(":")[0]
                weights = np.concatenate([p.detach().ravel().numpy() for p in model.policy.parameters()])
                statistics = [env.obs_rms.mean, env.obs_rms.var, env.ret_rms.var, env.returns]
                finite = bool(np.isfinite(weights).all() and all(np.isfinite(s).all() for s in statistics))
                if isinstance(model, TD3Lag):
                    finite = finite and bool(np.isfinite(model.lagrange.value))
                actions = bool(np.isfinite(np.stack(wrapped.received)).all())
                ok = finite and actions
                passed, total = passed + ok, total + 1
                rows.append(f"| {cls.__name__} | {field} | {mode} | {outcome} | {finite} | {actions} | "
                            f"{'pass' if ok else 'FAIL'} |")  # fmt: skip
    return [f"**Non-finite data: {passed} of {total} passed** (through VecNormalize).", "",
            "| learner | non-finite | nonfinite= | outcome | weights, statistics, λ finite | executed actions "
            "finite | verdict |", "|---|---|---|---|---|---|---|", *rows]  # fmt: skip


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
    for name in ("callback", "wrapper"):
        cases.append((f"hostile {name} config", [*base, "--conf", str(hostile / f"{name}.yml")]))
    for label, args in cases:
        scratch = Path(tempfile.mkdtemp(prefix="faults_"))
        process = zoo(scratch, *args)
        _, err = process.communicate(timeout=300)
        lines = [line for line in err.strip().splitlines() if "Warning" not in line and not line.startswith("  ")]
        folder = scratch / "logs" / "lsdpg"
        no_folder = not folder.exists() or not any(folder.iterdir())
        no_file = not (scratch / "pwned").exists()
        ok = process.returncode == 2 and len(lines) == 1 and "Traceback" not in err and no_folder and no_file
        passed += ok
        rows.append(f"| {label} | {process.returncode} | {lines[-1] if lines else ''} | {no_folder} | {no_file} | "
                    f"{'pass' if ok else 'FAIL'} |")  # fmt: skip
    return [f"**User errors and hostile configs: {passed} of {len(cases)} passed** (exit 2, one line, no "
            "traceback, no run folder, no file created).", "",
            "| case | exit | the line | no run folder | no file created | verdict |", "|---|---|---|---|---|---|",
            *rows]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interrupts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "faults.md"))
    args = parser.parse_args()
    from zoo.provenance import git_commit

    commit = git_commit()  # the code that runs (read before, not after: commits may land meanwhile)
    sections = [user_errors(), nonfinite(), interrupts(args.interrupts, random.Random(args.seed))]
    text = [f"# Fault matrix (issue 35), commit {commit}", "",
            f"`python benchmarks/faults.py --interrupts {args.interrupts}` on this project's 2-core CPU machine.", ""]
    for section in sections:
        text += [*section, ""]
    Path(args.out).write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
