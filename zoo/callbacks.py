"""Callbacks whose files a kill cannot break: every write goes to a temporary file in the same folder
and is renamed over the target (``os.replace`` is atomic on POSIX and Windows), so a file on disk is
always a complete old or new version. Leftovers of a killed write are hidden ``.*.tmp*`` files that
nothing reads.
"""

from __future__ import annotations

import os
import pickle
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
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


def rng_state(model: Any) -> dict[str, Any]:
    """Every random-number state a learner draws from: torch's (CPU and CUDA), numpy's and Python's global
    generators and the action space's (target noise, buffer sampling, sampled actions); and what a resume
    needs of the environments: each one's episode in progress (:mod:`zoo.episodes`, where the training env
    records it) and ``VecNormalize``'s running returns (its pickle leaves them out)."""
    state = {
        "torch": th.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - the legacy global generator SB3 samples buffers with
        "random": random.getstate(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    env = model.get_env()
    if env is not None and env.has_attr("episode_record"):
        state["episodes"] = env.env_method("episode_record")
    normalizer = model.get_vec_normalize_env()
    if normalizer is not None:
        state["vecnormalize_returns"] = np.array(normalizer.returns, copy=True)
    return state


def restore_rng_state(model: Any, state: dict[str, Any]) -> None:
    th.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["random"])
    model.action_space.np_random.bit_generator.state = state["action_space"]
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


def restore_episodes(model: Any, state: dict[str, Any]) -> str | None:
    """Put every training environment back into its checkpoint's episode (:mod:`zoo.episodes`) and
    ``VecNormalize``'s running returns; ``None`` when the model continues exactly from its saved last
    observation, else why not (the model then starts new episodes: ``_last_obs`` is cleared)."""
    env, records = model.get_env(), state.get("episodes")
    why = None
    if records is None or model._last_obs is None:
        why = "the checkpoint holds no episode in progress (written before resumes rebuilt it)"
    elif len(records) != env.num_envs or not env.has_attr("rebuild_episode") or None in records:
        why = f"the checkpoint's {len(records)} episodes do not fit {env.num_envs} environment(s)"
    else:
        rebuilt = [env.env_method("rebuild_episode", record, indices=[i])[0] for i, record in enumerate(records)]
        normalizer = model.get_vec_normalize_env()
        saved = model._last_obs if normalizer is None else model._last_original_obs
        if not _same_observations(rebuilt, saved):
            why = "the rebuilt episodes differ from the checkpoint's (the environment draws from a generator of "
            why += "its own)"
        elif normalizer is not None:
            normalizer.returns = np.array(state["vecnormalize_returns"], copy=True)
            normalizer.old_obs = saved
    if why is not None:
        model._last_obs = None  # learn() resets the environments: new episodes
    return why


def _same_observations(rebuilt: list[Any], saved: Any) -> bool:
    """Whether each environment's rebuilt observation is the saved batch's row (arrays or dicts of them)."""

    def same(value: Any, batch: Any, index: int) -> bool:
        batch = np.asarray(batch)
        return np.array_equal(np.asarray(value, dtype=batch.dtype), batch[index])

    for index, observation in enumerate(rebuilt):
        pairs = observation.items() if isinstance(observation, dict) else [(None, observation)]
        if not all(same(value, saved if key is None else saved[key], index) for key, value in pairs):
            return False
    return True


def save_rng_state(model: Any, path: Path) -> None:
    atomic_save(lambda tmp: Path(tmp).write_bytes(pickle.dumps(rng_state(model))), path)


class AtomicCheckpointCallback(CheckpointCallback):
    """stable-baselines3's ``CheckpointCallback`` with every file written atomically and the model last:
    a checkpoint ``rl_model_<N>_steps.zip`` on disk means its companions of the same step
    (``rl_model_replay_buffer_<N>_steps.pkl``, ``rl_model_vecnormalize_<N>_steps.pkl`` when asked for, and
    ``rl_model_rng_<N>_steps.pkl``) were complete before it.

    A checkpoint is written between steps, where nothing of a step is half done: at the start of the
    rollout after step ``N`` (stable-baselines3 calls ``on_step`` after ``env.step`` but *before* storing
    that step's transition and updating on it). It holds the buffer through step ``N``, the weights and
    optimisers after update ``N``, and the random-number states (:func:`rng_state`), so that a run resumed
    from it (``train -i``) on a task whose episode ends at step ``N`` repeats the straight run exactly.
    ``save_freq`` counts steps of the VecEnv as in stable-baselines3; with ``train_freq`` of several steps
    the checkpoint is the first rollout start at or after each multiple.
    """

    def __init__(self, *args: Any, status: Any = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.status = status  # zoo.stopping.RunStatus: status.yml says the step of each checkpoint written

    def _init_callback(self) -> None:
        super()._init_callback()
        self._next_save = self.save_freq * self.training_env.num_envs

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:  # the last step's updates are done too: also between steps
        self._on_rollout_start()

    def _on_rollout_start(self) -> None:
        if self.num_timesteps < self._next_save:
            return
        while self._next_save <= self.num_timesteps:
            self._next_save += self.save_freq * self.training_env.num_envs
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            atomic_save(self.model.save_replay_buffer, Path(self._checkpoint_path("replay_buffer_", extension="pkl")))
        vec_normalize = self.model.get_vec_normalize_env()
        if self.save_vecnormalize and vec_normalize is not None:
            atomic_save(vec_normalize.save, Path(self._checkpoint_path("vecnormalize_", extension="pkl")))
        save_rng_state(self.model, Path(self._checkpoint_path("rng_", extension="pkl")))
        atomic_save(self.model.save, Path(self._checkpoint_path(extension="zip")))
        if self.status is not None:
            self.status.write()
