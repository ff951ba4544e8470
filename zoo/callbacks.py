"""Callbacks whose files a kill cannot break: every write goes to a temporary file in the same folder
and is renamed over the target (``os.replace`` is atomic on POSIX and Windows), so a file on disk is
always a complete old or new version. Leftovers of a killed write are hidden ``.*.tmp*`` files that
nothing reads.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback


def atomic_save(save: Callable[[Path], Any], path: Path) -> None:
    """``save(tmp)`` then rename over ``path``: a failed or killed save never destroys the previous file."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    save(tmp)
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_save(lambda tmp: Path(tmp).write_text(text), path)


class _SaveBest(BaseCallback):
    """EvalCallback's ``callback_on_new_best``: ``best_model.zip``, written atomically."""

    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        atomic_save(self.model.save, self.path)
        return True


class _PublishEvaluations(BaseCallback):
    """EvalCallback's ``callback_after_eval``: renames the evaluations it just wrote into place."""

    def __init__(self, tmp: Path, path: Path):
        super().__init__()
        self.tmp, self.path = Path(tmp), Path(path)

    def _on_step(self) -> bool:
        if self.tmp.is_file():
            os.replace(self.tmp, self.path)
        return True


class AtomicEvalCallback(EvalCallback):
    """stable-baselines3's ``EvalCallback`` writing ``best_model.zip`` and ``evaluations.npz`` into
    ``run_dir`` atomically (SB3 writes both in place, so a kill inside the write destroys the previous
    best model). Other keyword arguments: as ``EvalCallback``."""

    def __init__(self, eval_env: Any, run_dir: Path, **kwargs: Any):
        run_dir = Path(run_dir)
        super().__init__(
            eval_env,
            callback_on_new_best=_SaveBest(run_dir / "best_model.zip"),
            callback_after_eval=_PublishEvaluations(run_dir / ".evaluations.tmp.npz", run_dir / "evaluations.npz"),
            best_model_save_path=None,
            log_path=str(run_dir),
            **kwargs,
        )
        self.log_path = str(run_dir / ".evaluations.tmp")  # np.savez adds ".npz"; published after each evaluation


class AtomicCheckpointCallback(CheckpointCallback):
    """stable-baselines3's ``CheckpointCallback`` with every file written atomically and the model last:
    a checkpoint ``rl_model_<N>_steps.zip`` on disk means its companions of the same step
    (``rl_model_replay_buffer_<N>_steps.pkl``, ``rl_model_vecnormalize_<N>_steps.pkl``, when asked for)
    were complete before it."""

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq != 0:
            return True
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            atomic_save(self.model.save_replay_buffer, Path(self._checkpoint_path("replay_buffer_", extension="pkl")))
        vec_normalize = self.model.get_vec_normalize_env()
        if self.save_vecnormalize and vec_normalize is not None:
            atomic_save(vec_normalize.save, Path(self._checkpoint_path("vecnormalize_", extension="pkl")))
        atomic_save(self.model.save, Path(self._checkpoint_path(extension="zip")))
        return True
