"""Stopping a run cleanly, and saying on disk how it ended.

A first Ctrl-C or SIGTERM (what a scheduler sends) only *asks*: :class:`StopOnRequest` makes the callback
list return ``False`` after the step in progress, so stable-baselines3 leaves ``learn()`` between two steps,
never inside an update, and the run saves what it has. A second signal stops at once
(:class:`HardStop`): nothing more is written and the files already on disk (checkpoints, the last
atomic save) are what is left. Subprocess environments are closed with a timeout and terminated if they
do not answer (stable-baselines3's ``SubprocVecEnv.close()`` waits forever for a worker that does not).

``<run>/status.yml`` says how the run ended: ``state`` is ``running`` (or killed: nothing updated it),
``finished``, ``interrupted`` or ``failed``, with ``steps`` done of ``n_timesteps``, ``updated`` (when it was
written, UTC), ``wall_time_s`` and the writing process (``host``, ``pid``: :func:`running_elsewhere`). While a
run trains, :class:`RunStatus` rewrites it after every checkpoint and at least every :data:`STATUS_EVERY_S`
seconds, so a killed run's ``running`` status says the last step written.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import SubprocVecEnv, VecEnv

from zoo.callbacks import atomic_write_text

CLOSE_TIMEOUT_S = 10.0
STATUS_EVERY_S = 5.0  # how often a training run rewrites its running status.yml (a small atomic write)


class HardStop(KeyboardInterrupt):
    """A second signal: stop now, write nothing more."""


@dataclass
class StopRequest:
    signum: int | None = None

    @property
    def requested(self) -> bool:
        return self.signum is not None


@contextmanager
def graceful_stop() -> Iterator[StopRequest]:
    """SIGINT and SIGTERM ask ``request`` to stop; a second one raises :class:`HardStop`. Outside the main
    thread (where Python cannot install handlers) the request is never set and signals act as before."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handle(signum: int, frame: Any) -> None:
        if request.requested:
            raise HardStop(signum)
        request.signum = signum
        name = signal.Signals(signum).name
        print(
            f"{name}: stopping after this step and saving (send it again to stop at once)", file=sys.stderr, flush=True
        )

    previous = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield request
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


class StopOnRequest(BaseCallback):
    """Ends ``learn()`` after the current step once ``request`` is set."""

    def __init__(self, request: StopRequest):
        super().__init__()
        self.request = request

    def _on_step(self) -> bool:
        return not self.request.requested


def _subprocess_env(env: Any) -> SubprocVecEnv | None:
    while env is not None:
        if isinstance(env, SubprocVecEnv):
            return env
        env = getattr(env, "venv", None)
    return None


def _close(env: VecEnv) -> None:
    try:
        env.close()
    except (BrokenPipeError, EOFError, ConnectionResetError, OSError):
        pass  # workers already gone


def close_envs(*envs: VecEnv | None, timeout: float = CLOSE_TIMEOUT_S) -> None:
    """``env.close()`` of each (``None`` skipped) within ``timeout`` seconds; subprocess workers that do
    not answer by then are terminated (then killed)."""
    for env in envs:
        if env is None:
            continue
        closing = threading.Thread(target=_close, args=(env,), daemon=True)
        closing.start()
        closing.join(timeout)
        subprocess_env = _subprocess_env(env)
        if closing.is_alive() and subprocess_env is not None:
            for process in subprocess_env.processes:
                process.terminate()
            for process in subprocess_env.processes:
                process.join(2.0)
                if process.is_alive():
                    process.kill()
            subprocess_env.closed = True


def write_status(run: Path, state: str, steps: int, n_timesteps: int, wall_time_s: float | None = None) -> None:
    status = {
        "state": state,
        "steps": int(steps),
        "n_timesteps": int(n_timesteps),
        "updated": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }
    if wall_time_s is not None:
        status["wall_time_s"] = round(float(wall_time_s), 3)
    atomic_write_text(Path(run) / "status.yml", yaml.safe_dump(status))


class RunStatus(BaseCallback):
    """Keeps ``status.yml`` at ``running`` with the step reached: at the start, after every checkpoint
    (:meth:`write`, called by the checkpoint callback) and between rollouts every ``every_s`` seconds."""

    def __init__(self, run: Path, n_timesteps: int, every_s: float = STATUS_EVERY_S):
        super().__init__()
        self.run, self.n_timesteps, self.every_s = Path(run), int(n_timesteps), float(every_s)
        self._start = self._last = time.perf_counter()

    def write(self, state: str = "running") -> None:
        self._last = time.perf_counter()
        steps = 0 if self.model is None else self.model.num_timesteps
        write_status(self.run, state, steps, self.n_timesteps, self._last - self._start)

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()
        self.write()

    def _on_rollout_start(self) -> None:
        if time.perf_counter() - self._last >= self.every_s:
            self.write()

    def _on_step(self) -> bool:
        return True


def read_status(run: Path) -> dict[str, Any] | None:
    """``status.yml`` of a run folder (``None`` for runs written before it existed)."""
    path = Path(run) / "status.yml"
    if not path.is_file():
        return None
    try:
        status = yaml.safe_load(path.read_text())
    except yaml.YAMLError:
        return None
    return status if isinstance(status, dict) else None


def running_elsewhere(run: Path) -> int | None:
    """The pid of another live process on this machine whose run folder ``run`` is (its ``status.yml`` says
    ``running``), else ``None``: a killed run's folder, or one written on another machine, is not claimed."""
    status = read_status(run) or {}
    pid = status.get("pid")
    if status.get("state") != "running" or status.get("host") != socket.gethostname() or not isinstance(pid, int):
        return None
    if pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)  # signal 0: does the process exist?
    except ProcessLookupError:
        return None
    except PermissionError:  # it exists, another user's
        pass
    return pid


def describe_status(run: Path) -> str | None:
    """``"interrupted at step 1632 of 3000"``, ``"finished"``, …; ``None`` without a status file."""
    status = read_status(run)
    if status is None:
        return None
    state, steps, total = status.get("state"), status.get("steps"), status.get("n_timesteps")
    if state == "finished":
        return "finished"
    if state == "running":
        when = f" at {status['updated']}" if status.get("updated") else ""
        return f"running, or killed: not finished (last written at step {steps} of {total}{when})"
    return f"{state} at step {steps} of {total}"
