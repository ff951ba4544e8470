"""Load a trained run and evaluate it: mean ± std of the return and of the cost (``info["cost"]``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled
from stable_baselines3.common.vec_env import VecNormalize, VecVideoRecorder

from zoo.config import build_config, read_yaml
from zoo.errors import ZooError
from zoo.experiment import make_env, run_dirs
from zoo.registry import AlgoSpec
from zoo.stopping import describe_status


def find_run(log_folder: Path, spec: AlgoSpec, env_id: str, exp_id: int) -> Path:
    """``<log>/<algo>/<env>_<exp_id>``; ``exp_id = 0`` is the latest run."""
    root = Path(log_folder) / spec.name
    runs = run_dirs(root, env_id)
    if not runs:
        raise ZooError(f"no {spec.name} run for {env_id} under {root}; train one first (lipsafe-zoo train ...)")
    if exp_id == 0:
        return runs[-1][1]
    for number, path in runs:
        if number == exp_id:
            return path
    raise ZooError(f"no run {env_id}_{exp_id} under {root}; runs: {', '.join(p.name for _, p in runs)}")


_CHECKPOINT = re.compile(r"rl_model_(?P<steps>\d+)_steps\.zip")


def _episodes(model, env, n_episodes: int, render: bool, deterministic: bool):
    """Returns, costs and lengths of ``n_episodes`` episodes, and whether the task reported ``info["cost"]``."""
    returns, costs, lengths = [], [], []
    obs, cost, reported = env.reset(), 0.0, False
    state, starts = None, np.ones(env.num_envs, dtype=bool)  # the model's memory (SafeLSDPG's deployed shield)
    while len(returns) < n_episodes:
        action, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
        obs, _, dones, infos = env.step(action)
        starts = dones
        cost += float(infos[0].get("cost", 0.0))
        reported = reported or "cost" in infos[0]
        if render:
            env.render()
        if dones[0]:
            returns.append(infos[0]["episode"]["r"])  # Monitor's un-normalised return
            lengths.append(infos[0]["episode"]["l"])
            costs.append(cost)
            cost = 0.0
    return returns, costs, lengths, reported


def evaluate_run(
    spec: AlgoSpec,
    env_id: str,
    log_folder: Path,
    exp_id: int = 0,
    load_best: bool = False,
    n_episodes: int = 10,
    render: bool = False,
    seed: int = 0,
    device: str = "auto",
    deterministic: bool = True,
    load_checkpoint: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    video_folder: Path | None = None,
    video_length: int = 1000,
) -> dict[str, float]:
    """Episodes of the run's deterministic policy, with the run's wrappers and normalisation: its final
    model, its best (``load_best``) or its checkpoint of step ``load_checkpoint`` (with that step's
    normalisation statistics)."""
    run = find_run(log_folder, spec, env_id, exp_id)
    if load_checkpoint == -1:  # --load-last-checkpoint: the latest one
        steps = [int(m["steps"]) for p in run.glob("rl_model_*_steps.zip") if (m := _CHECKPOINT.fullmatch(p.name))]
        if not steps:
            raise ZooError(f"{run} has no checkpoint rl_model_<N>_steps.zip (train with --save-freq N)")
        load_checkpoint = max(steps)
    if load_checkpoint is not None:
        model_path = run / f"rl_model_{load_checkpoint}_steps.zip"
        if not model_path.is_file():
            steps = sorted(int(p.name.split("_")[2]) for p in run.glob("rl_model_*_steps.zip"))
            raise ZooError(f"{model_path} does not exist; checkpoints of {run.name}: {steps or 'none (--save-freq)'}")
    else:
        model_path = run / ("best_model.zip" if load_best else f"{env_id}.zip")
    if not model_path.is_file():
        hint = " (it is written by evaluations during training: --eval-freq)" if load_best else ""
        raise ZooError(f"{model_path} does not exist{hint}")
    hyperparams = read_yaml(run / env_id / "config.yml")
    if env_kwargs:
        hyperparams = {**hyperparams, "env_kwargs": {**(hyperparams.get("env_kwargs") or {}), **env_kwargs}}
    config = build_config(spec, env_id, f"{run / env_id / 'config.yml'}", hyperparams)
    if video_folder is not None:
        check_video_dependencies()
    render_mode = "rgb_array" if video_folder is not None else "human" if render else None
    env = make_env(config, 1, seed, render_mode=render_mode)
    stats = run / env_id / "vecnormalize.pkl"
    if load_checkpoint is not None:
        stats = run / f"rl_model_vecnormalize_{load_checkpoint}_steps.pkl"
    if config.normalize is not None:
        if not stats.is_file():
            raise ZooError(f"{run} was trained with normalize but {stats} is missing")
        env = VecNormalize.load(str(stats), env)
        env.training, env.norm_reward = False, False
    try:
        model = spec.cls.load(model_path, env=env, device=device)
    except Exception as error:
        raise ZooError(f"cannot load {model_path} as a {spec.name} model ({error})") from error
    if video_folder is not None:  # stable-baselines3's recorder: the first video_length steps, as an .mp4
        env = VecVideoRecorder(
            env, str(video_folder), record_video_trigger=lambda step: step == 0, video_length=video_length,
            name_prefix=f"{spec.name}-{env_id}",
        )  # fmt: skip
        render = False
    try:
        returns, costs, lengths, reported = _episodes(model, env, n_episodes, render, deterministic)
    except DependencyNotInstalled as error:  # rendering needs pygame (gymnasium[classic-control])
        raise ZooError(
            f"rendering {env_id} needs a missing dependency ({error}); pip install -e '.[render]', or pass --no-render"
        ) from None
    finally:
        env.close()
    return {
        "run": str(run),
        "model": str(model_path),
        "run_status": describe_status(run) or "unknown (no status.yml)",
        "episodes": n_episodes,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "cost_mean": float(np.mean(costs)),
        "cost_std": float(np.std(costs)),
        "cost_reported": reported,
        "length_mean": float(np.mean(lengths)),
        **({"video_folder": str(video_folder)} if video_folder is not None else {}),
    }


def check_video_dependencies() -> None:
    """Recording needs moviepy (stable-baselines3's VecVideoRecorder) and, for gymnasium's classic-control
    tasks, pygame: both in the ``render`` extra."""
    import importlib.util

    missing = [name for name in ("moviepy", "pygame") if importlib.util.find_spec(name) is None]
    if missing:
        raise ZooError(f"recording a video needs {' and '.join(missing)}: pip install -e '.[render]'")
