"""Building environments and models from a :class:`~zoo.config.Config`, and one training run.

Shared by ``train``, ``optimize`` and ``benchmark`` so that all three train exactly the same way.
Output layout (rl-baselines3-zoo's)::

    <log_folder>/<algo>/<env>_<run>/
        <env>.zip              final model (also written when training is interrupted)
        best_model.zip         best evaluation (EvalCallback), evaluations.npz
        rl_model_<steps>_steps.zip   checkpoints (--save-freq), with rl_model_rng_<steps>_steps.pkl
        0.monitor.csv ...      one Monitor file per environment
        safety.csv             SafetyMetricsCallback, one row per training episode
        <algo>_1/events.*      the tensorboard run (unless -tb sends it elsewhere)
        replay_buffer.pkl      with --save-replay-buffer
        rng.pkl                the random-number states of the final model (train -i restores them)
        status.yml             how the run ended (zoo.stopping)
        <env>/config.yml, args.yml, vecnormalize.pkl
"""

from __future__ import annotations

import difflib
import inspect
import pickle
import re
import shutil
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml
from gymnasium.error import DependencyNotInstalled
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecCheckNan,
    VecEnv,
    VecNormalize,
    VecTransposeImage,
)

import lipsafe  # noqa: F401  (registers the lipsafe environments)
from lipsafe.common.controllers import ControllerError
from lipsafe.common.finite import CheckedTransitions
from lipsafe.safety import SafetyMetricsCallback
from zoo.callbacks import (
    AtomicCheckpointCallback,
    AtomicEvalCallback,
    atomic_save,
    atomic_write_text,
    restore_episodes,
    restore_rng_state,
    save_rng_state,
)
from zoo.config import Config, load_config
from zoo.episodes import RecordedEpisode
from zoo.errors import MissingEntryError, TrainingFailed, ZooError
from zoo.packages import env_source
from zoo.registry import ALGOS, AlgoSpec
from zoo.stopping import HardStop, RunStatus, StopOnRequest, close_envs, graceful_stop, write_status

VEC_ENVS = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}


def check_env_id(env_id: str) -> None:
    """Raise a :class:`ZooError` (with a did-you-mean) unless gymnasium knows ``env_id``."""
    if env_id not in gym.registry:
        try:  # Fetch* environments register on import
            import gymnasium_robotics

            gym.register_envs(gymnasium_robotics)
        except ImportError:
            if env_id.startswith(("Fetch", "HandManipulate", "AntMaze", "PointMaze")):
                raise ZooError(
                    f"{env_id} needs gymnasium-robotics: pip install -e '.[robotics]'"
                ) from None
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ZooError(
            f"unknown environment {env_id!r}{hint} (your own task: --gym-packages mymodule, the module that "
            "registers it, or --env mymodule:MyTask-v0)"
        )


def dependency_hint(env_id: str, error: Exception) -> str:
    """The extra to install for an environment whose dependency is missing."""
    module = gym.spec(env_id).entry_point if env_id in gym.registry else ""
    if "mujoco" in str(module) or "mujoco" in str(error).lower():
        return "pip install -e '.[mujoco]'"
    if "pygame" in str(error).lower():
        return "pip install -e '.[render]' (or pass --no-render)"
    return "install the package the message names"


def make_probe_env(env_id: str, env_kwargs: dict[str, Any] | None = None, **kwargs: Any) -> gym.Env:
    """``gym.make``, with a missing dependency (MuJoCo, pygame) as a one-line error naming the extra."""
    try:
        return gym.make(env_id, **(env_kwargs or {}), **kwargs)
    except DependencyNotInstalled as error:
        raise ZooError(f"{env_id} needs a missing dependency ({error}); {dependency_hint(env_id, error)}") from error


def _wrapper(config: Config, subprocess_worker: bool = False, record_episodes: bool = False):
    """The configured wrappers as a ``wrapper_class``, with :class:`~zoo.episodes.RecordedEpisode` outermost
    when ``record_episodes`` (a training env: ``train -i`` rebuilds its episode in progress). In a
    SubprocVecEnv worker it also makes the worker ignore Ctrl-C: the main process stops training and closes
    the workers itself (otherwise each worker dies on the same SIGINT with a traceback, and the main
    process's ``close()`` on a broken pipe)."""
    if not config.env_wrappers and not subprocess_worker and not record_episodes:
        return None

    def wrap(env: gym.Env) -> gym.Env:
        if subprocess_worker:  # the main process decides when to stop (zoo.stopping), also for a group's SIGTERM
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for cls, kwargs in config.env_wrappers:
            env = cls(env, **kwargs)
        return RecordedEpisode(env) if record_episodes else env

    return wrap


def probe_spaces(spec: AlgoSpec, config: Config) -> tuple[gym.Space, gym.Space]:
    """Make one environment (wrapped as configured) to check that the algorithm can act in it."""
    try:
        env = make_probe_env(config.env_id, config.env_kwargs)
    except TypeError as error:
        raise ZooError(f"{config.blame('env_kwargs')}: env_kwargs do not fit {config.env_id} ({error})") from error
    wrap = _wrapper(config)
    env = wrap(env) if wrap else env
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    spec.check_spaces(observation_space, action_space, config.env_id)
    return observation_space, action_space


def load_checked_config(
    spec: AlgoSpec, env_id: str, conf_file: str | None = None, overrides: dict[str, Any] | None = None
) -> Config:
    """The config of ``spec`` for ``env_id``, checked against the environment's spaces. Without an
    entry, an algorithm that cannot act in the environment at all says so first."""
    check_env_id(env_id)
    try:
        config = load_config(spec, env_id, conf_file, overrides)
    except MissingEntryError:
        env = make_probe_env(env_id)
        observation_space, action_space = env.observation_space, env.action_space
        env.close()
        spec.check_spaces(observation_space, action_space, env_id)
        raise
    probe_spaces(spec, config)
    return config


def make_env(
    config: Config,
    n_envs: int,
    seed: int,
    monitor_dir: Path | None = None,
    vec_env: str = "dummy",
    render_mode: str | None = None,
    record_episodes: bool = False,
) -> VecEnv:
    """``n_envs`` Monitor-wrapped copies of the configured environment (without normalisation);
    ``record_episodes``: each also keeps its episode in progress for a resume (:mod:`zoo.episodes`)."""
    env_kwargs = dict(config.env_kwargs)
    if render_mode is not None:
        env_kwargs["render_mode"] = render_mode
    return make_vec_env(
        env_source(config.env_id, vec_env),
        n_envs=n_envs,
        seed=seed,
        monitor_dir=None if monitor_dir is None else str(monitor_dir),
        wrapper_class=_wrapper(config, subprocess_worker=vec_env == "subproc", record_episodes=record_episodes),
        env_kwargs=env_kwargs,
        vec_env_cls=VEC_ENVS[vec_env],
    )


def build_model(
    spec: AlgoSpec,
    config: Config,
    env: VecEnv,
    seed: int,
    tensorboard_log: str | None,
    device: str = "auto",
    verbose: int = 1,
) -> BaseAlgorithm:
    kwargs = dict(config.model_kwargs)
    if spec.uses_action_noise:
        kwargs["action_noise"] = config.action_noise(env.action_space.shape[0])
    try:
        return spec.cls(
            config.policy, env, seed=seed, tensorboard_log=tensorboard_log, device=device, verbose=verbose, **kwargs
        )
    except (ValueError, TypeError) as error:  # the algorithms' own argument checks name the problem
        hint = _policy_kwargs_hint(spec, config, str(error))
        raise ZooError(f"{config.blame(str(error))}: {spec.name} rejected the configuration: {error}{hint}") from error


def _policy_kwargs_hint(spec: AlgoSpec, config: Config, message: str) -> str:
    """``; did you mean 'net_arch'?`` for a policy keyword the policy class does not take."""
    match = re.search(r"(\w+)\.__init__\(\) got an unexpected keyword argument '(\w+)'", message)
    policy = getattr(spec.cls, "policy_aliases", {}).get(config.policy)
    if match is None or policy is None or match[1] != policy.__name__:
        return ""
    accepted = {
        name
        for klass in policy.__mro__
        if "__init__" in klass.__dict__
        for name in inspect.signature(klass.__dict__["__init__"]).parameters
        if name not in ("self", "args", "kwargs")
    }
    close = difflib.get_close_matches(match[2], sorted(accepted), n=1)
    return f" (policy_kwargs); did you mean {close[0]!r}?" if close else " (policy_kwargs)"


def remove_run_folder(run: Path) -> None:
    """A run folder that holds no model, and the ``<algo>/`` and log folders above it if nothing else is there."""
    shutil.rmtree(run, ignore_errors=True)
    for parent in (run.parent, run.parent.parent):
        try:
            parent.rmdir()
        except OSError:  # not empty, or not there
            break


def run_dirs(log_root: Path, env_id: str) -> list[tuple[int, Path]]:
    """The run folders ``<log_root>/<env>_<n>`` as ``(n, path)``, in run order."""
    runs = []
    for path in log_root.glob(f"{env_id}_*"):
        number = path.name.rsplit("_", 1)[1]
        if path.is_dir() and number.isdigit():
            runs.append((int(number), path))
    return sorted(runs)


def next_run_dir(log_root: Path, env_id: str) -> Path:
    """``<log_root>/<env>_<n+1>`` where ``n`` is the latest existing run (rl-zoo's numbering)."""
    return log_root / f"{env_id}_{max((n for n, _ in run_dirs(log_root, env_id)), default=0) + 1}"


@dataclass
class TrainOptions:
    """What the command line decides about a run (the config decides the rest)."""

    log_folder: Path = Path("logs")
    seed: int = 0
    tensorboard_log: str | None = None  # None: the tensorboard run goes into the run folder
    eval_freq: int = 25_000
    eval_episodes: int = 5
    save_freq: int = -1
    vec_env: str = "dummy"
    device: str = "auto"
    progress: bool = False
    log_interval: int = -1  # -1: the algorithm's own default (SB3: 4 episodes off-policy)
    n_eval_envs: int = 1
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)  # the evaluation env's, beside env_kwargs
    trained_agent: str | None = None
    save_replay_buffer: bool = False
    verbose: int = 1
    extra_callbacks: list[BaseCallback] = field(default_factory=list)
    args: dict[str, Any] = field(default_factory=dict)  # written to args.yml
    run_dir: Path | None = None  # None: the next <log_folder>/<algo>/<env>_<n>


@dataclass
class RunResult:
    save_path: Path
    model: BaseAlgorithm
    safety: dict[str, Any]
    wall_time_s: float
    interrupted: bool


def normalized_env(env: VecEnv, config: Config, stats: Path | None, training: bool) -> VecEnv:
    if config.normalize is None:
        return env
    if stats is not None and stats.is_file():
        try:
            env = VecNormalize.load(str(stats), env)
        except Exception as error:  # a truncated or foreign pickle
            raise ZooError(f"cannot read the normalisation statistics {stats} ({type(error).__name__}: {error}); "
                           "remove it to start with fresh statistics, or pass the checkpoint it belongs to") from None
    else:
        env = VecNormalize(env, **config.normalize)
    env.training = training
    if not training:
        env.norm_reward = False
    return env


def check_trained_by(trained: Path, spec: AlgoSpec) -> None:
    """Refuse to continue, under ``--algo spec``, a zoo run folder's model trained by another algorithm
    (its ``<env>/args.yml`` says which)."""
    for args_file in sorted(trained.parent.glob("*/args.yml")):
        algo = (yaml.safe_load(args_file.read_text()) or {}).get("algo")
        if algo is not None and algo != spec.name:
            raise ZooError(f"-i {trained} was trained with --algo {algo} ({args_file}); continue it with --algo {algo}")


def load_trained(spec: AlgoSpec, trained: Path, env: VecEnv, device: str, tensorboard_log: str) -> BaseAlgorithm:
    """``spec.cls.load``, refusing a model whose policy is another registered algorithm's."""
    try:
        # force_reset=False: the saved last observation stays, and restore_rng rebuilds the episode it belongs to
        model = spec.cls.load(trained, env=env, device=device, tensorboard_log=tensorboard_log, force_reset=False)
    except Exception as error:  # a corrupted or foreign zip: say which file and why
        raise ZooError(f"-i {trained}: cannot load it as a {spec.name} model ({error})") from error
    own = set(getattr(spec.cls, "policy_aliases", {}).values())
    policy_class = type(model.policy)
    if policy_class not in own:
        owners = [s.name for s in ALGOS.values() if policy_class in getattr(s.cls, "policy_aliases", {}).values()]
        if owners:
            raise ZooError(
                f"-i {trained} holds a {policy_class.__name__} ({'/'.join(owners)}), not a {spec.name} policy; "
                f"continue it with --algo {owners[0]}"
            )
    return model


CHECKPOINT = re.compile(r"(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip")


@dataclass
class Companions:
    """The replay buffer, normalisation statistics and random-number states that belong to a model file."""

    buffer: Path
    stats: Path
    rng: Path


def companions(trained: Path, env_id: str) -> Companions:
    """A checkpoint's own files of the same step (``rl_model_replay_buffer_<N>_steps.pkl``,
    ``rl_model_vecnormalize_<N>_steps.pkl``); a final model's ``replay_buffer.pkl`` and
    ``<env>/vecnormalize.pkl`` beside it."""
    match = CHECKPOINT.fullmatch(trained.name)
    if match is None:
        folder = trained.parent
        return Companions(folder / "replay_buffer.pkl", folder / env_id / "vecnormalize.pkl", folder / "rng.pkl")
    prefix, steps = match["prefix"], match["steps"]
    return Companions(
        trained.parent / f"{prefix}_replay_buffer_{steps}_steps.pkl",
        trained.parent / f"{prefix}_vecnormalize_{steps}_steps.pkl",
        trained.parent / f"{prefix}_rng_{steps}_steps.pkl",
    )


def warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def restore_rng(model: BaseAlgorithm, trained: Path, found: Companions, seed: int) -> None:
    """The random-number states saved with ``trained`` and the environments' episodes in progress
    (:func:`~zoo.callbacks.restore_episodes`), or (older files, or a final model of a run interrupted before
    this existed) a reseed with ``seed`` and new episodes, said out loud."""
    if not found.rng.is_file():
        warn(f"-i {trained}: no {found.rng.name} beside it, so the random-number generators are reseeded with "
             f"{seed}: the resumed run is not the straight run's continuation")
        model.set_random_seed(seed)
        model._last_obs = None  # new episodes
        return
    try:
        state = pickle.loads(found.rng.read_bytes())
        restore_rng_state(model, state)
    except Exception as error:  # truncated or foreign
        raise ZooError(f"cannot read the random-number states {found.rng} ({type(error).__name__}: {error}); "
                       "remove it to resume with a reseed") from None
    why = restore_episodes(model, state)
    if why is not None:
        warn(f"-i {trained}: {why}, so training resumes with new episodes: not the straight run's continuation")


def restore_buffer(model: BaseAlgorithm, trained: Path, found: Companions) -> None:
    """Load the replay buffer of ``trained``'s own step, or say that training resumes without one."""
    if not found.buffer.is_file():
        warn(f"-i {trained}: no {found.buffer.name} beside it, so training resumes at step {model.num_timesteps} "
             "with an empty replay buffer (train with --save-replay-buffer to save one with every model)")
        return
    try:
        model.load_replay_buffer(found.buffer)
    except Exception as error:  # a truncated or foreign pickle
        raise ZooError(f"cannot read the replay buffer {found.buffer} ({type(error).__name__}: {error}); remove it "
                       "to resume with an empty buffer, or pass the checkpoint it belongs to") from None
    rows = model.replay_buffer.size()
    expected = min(model.num_timesteps // max(model.n_envs, 1), model.replay_buffer.buffer_size)
    # A checkpoint holds its own step's transition (written between steps); files written before that
    # was so are one row short.
    if not expected - 1 <= rows <= expected:
        warn(f"{found.buffer} holds {rows} rows per environment but the model is at step {model.num_timesteps} "
             f"({expected} expected): it belongs to another step")


def _prepare_run(
    spec: AlgoSpec,
    config: Config,
    options: TrainOptions,
    save_path: Path,
    trained: Path | None,
    found: Companions | None,
    old_stats: Path | None,
    opened: list[VecEnv],
) -> tuple[BaseAlgorithm, SafetyMetricsCallback, list[BaseCallback]]:
    """The run folder's config files, the environments (appended to ``opened`` as they are made, so that a
    failure or an interrupt closes them), the model and the callbacks of :func:`train_run`."""
    params_path = save_path / config.env_id
    atomic_write_text(params_path / "config.yml", yaml.safe_dump(config.hyperparams, sort_keys=True))
    atomic_write_text(params_path / "args.yml", yaml.safe_dump(options.args, sort_keys=True))
    env = make_env(
        config, config.n_envs, options.seed, monitor_dir=save_path, vec_env=options.vec_env, record_episodes=True
    )
    opened.append(env)
    if not issubclass(spec.cls, CheckedTransitions):  # lipsafe's algorithms check what they store themselves
        env = VecCheckNan(env, raise_exception=True)
    tensorboard_log = (
        str(Path(options.tensorboard_log) / config.env_id) if options.tensorboard_log else str(save_path)
    )
    env = opened[0] = normalized_env(env, config, old_stats, training=True)
    model = (
        build_model(spec, config, env, options.seed, tensorboard_log, options.device, options.verbose)
        if trained is None
        else load_trained(spec, trained, env, options.device, tensorboard_log)
    )
    if trained is not None:
        model.verbose = options.verbose
        restore_rng(model, trained, found, options.seed)
        if spec.off_policy:
            restore_buffer(model, trained, found)

    safety = SafetyMetricsCallback(csv_path=save_path / "safety.csv")
    status = RunStatus(save_path, config.n_timesteps)
    callbacks: list[BaseCallback] = [safety, status, *options.extra_callbacks]
    callbacks += [cls(**kwargs) for cls, kwargs in config.callbacks]
    if options.eval_freq > 0:
        eval_config = replace(config, env_kwargs={**config.env_kwargs, **options.eval_env_kwargs})
        eval_env = make_env(eval_config, max(options.n_eval_envs, 1), options.seed + 10_000)
        opened.append(eval_env)
        if not issubclass(spec.cls, CheckedTransitions):  # the training env's wrapper type (SB3 checks it)
            eval_env = VecCheckNan(eval_env, raise_exception=True)
        eval_env = opened[1] = normalized_env(eval_env, config, None, training=False)
        if isinstance(model.get_env(), VecTransposeImage):  # SB3 wrapped the training env's frames: same type
            eval_env = opened[1] = VecTransposeImage(eval_env)
        callbacks.append(
            AtomicEvalCallback(
                eval_env,
                save_path,
                n_eval_episodes=options.eval_episodes,
                eval_freq=max(options.eval_freq // config.n_envs, 1),
                deterministic=True,
                verbose=options.verbose,
            )
        )
    if options.save_freq > 0:  # each checkpoint with the buffer (if asked) and statistics of its own step
        callbacks.append(
            AtomicCheckpointCallback(
                max(options.save_freq // config.n_envs, 1), str(save_path),
                save_replay_buffer=options.save_replay_buffer and spec.off_policy, save_vecnormalize=True,
                status=status,
            )
        )  # fmt: skip
    return model, safety, callbacks


def train_run(spec: AlgoSpec, config: Config, options: TrainOptions) -> RunResult:
    """Train one model as configured and write rl-zoo's run folder. Ctrl-C or SIGTERM stops training
    after the step in progress and still saves the model (and buffer and normalisation statistics), like
    rl-zoo; a second signal stops at once (:mod:`zoo.stopping`); an exception saves the model so far as
    ``<env>.partial.zip`` and fails with :class:`TrainingFailed`. ``status.yml`` says which."""
    probe_spaces(spec, config)
    trained = Path(options.trained_agent) if options.trained_agent else None
    if trained is not None and not trained.is_file():
        raise ZooError(f"-i {trained}: no such model file")
    if trained is not None:
        check_trained_by(trained, spec)
    found = None if trained is None else companions(trained, config.env_id)
    old_stats = None if found is None else found.stats
    if old_stats is not None and old_stats.is_file() and config.normalize is None:
        # The model was trained on normalised observations: it keeps seeing them that way.
        print(f"continuing with the normalisation statistics of {old_stats}", flush=True)
        config.normalize, config.hyperparams = {}, {**config.hyperparams, "normalize": True}
    elif old_stats is not None and config.normalize is not None and not old_stats.is_file():
        warn(f"-i {trained}: no {old_stats.name} for it, so observations are normalised with fresh statistics")
    save_path = options.run_dir or next_run_dir(options.log_folder / spec.name, config.env_id)
    params_path = save_path / config.env_id
    params_path.mkdir(parents=True)
    opened: list[VecEnv] = []
    try:
        model, safety, callbacks = _prepare_run(spec, config, options, save_path, trained, found, old_stats, opened)
    except (ZooError, KeyboardInterrupt):  # no run folder without a model (a later plain `enjoy` would pick
        close_envs(*opened)  # it), also for an interrupt before training: nothing was learnt
        remove_run_folder(save_path)
        raise
    env, eval_env = opened[0], (opened[1] if len(opened) > 1 else None)
    write_status(save_path, "running", model.num_timesteps, config.n_timesteps)
    start = time.perf_counter()
    try:
        with graceful_stop() as stop:
            model.learn(
                config.n_timesteps,
                callback=[*callbacks, StopOnRequest(stop)],
                tb_log_name=spec.name,
                reset_num_timesteps=trained is None,
                progress_bar=options.progress,
                **({"log_interval": options.log_interval} if options.log_interval > 0 else {}),
            )
    except ControllerError as error:  # the user's controller broke its contract before or while acting
        close_envs(env, eval_env)
        if model.num_timesteps == 0:  # nothing was learnt: no run folder, a user error
            remove_run_folder(save_path)
            named = config.hyperparams.get("initial_policy")
            raise ZooError(f"{error} (initial_policy: {named!r}, from {config.blame('initial_policy')})") from None
        write_status(save_path, "failed", model.num_timesteps, config.n_timesteps)
        raise TrainingFailed(f"training failed at step {model.num_timesteps}: {error}") from None
    except HardStop:
        write_status(save_path, "interrupted", model.num_timesteps, config.n_timesteps)
        close_envs(env, eval_env, timeout=2.0)
        print(f"stopped at once at step {model.num_timesteps}: the files already written are kept", flush=True)
        raise
    except Exception as error:  # keep what was learned, then fail in one line
        partial = save_path / f"{config.env_id}.partial.zip"
        atomic_save(model.save, partial)
        if options.save_replay_buffer and spec.off_policy:
            atomic_save(model.save_replay_buffer, save_path / "replay_buffer.partial.pkl")
        write_status(save_path, "failed", model.num_timesteps, config.n_timesteps)
        close_envs(env, eval_env)
        reason = " ".join(str(error).split())
        raise TrainingFailed(
            f"training failed at step {model.num_timesteps}: {type(error).__name__}: {reason}; "
            f"the model so far is in {partial}"
        ) from error
    interrupted = stop.requested
    if interrupted:
        print(f"interrupted at {model.num_timesteps} steps: saving the model so far", flush=True)
    wall_time = time.perf_counter() - start
    atomic_save(model.save, save_path / f"{config.env_id}.zip")
    if options.save_replay_buffer and spec.off_policy:
        atomic_save(model.save_replay_buffer, save_path / "replay_buffer.pkl")
    if isinstance(model.get_vec_normalize_env(), VecNormalize):
        atomic_save(model.get_vec_normalize_env().save, params_path / "vecnormalize.pkl")
    save_rng_state(model, save_path / "rng.pkl")
    close_envs(env, eval_env)
    state = "interrupted" if interrupted else "finished"
    write_status(save_path, state, model.num_timesteps, config.n_timesteps, wall_time)
    return RunResult(save_path, model, safety.summary(), wall_time, interrupted)
