"""``lipsafe-zoo`` (also ``python -m zoo``): train, evaluate, tune, benchmark and plot.

Bad input (unknown algorithm, environment or hyperparameter, an algorithm that cannot act in the
environment's spaces) prints one message and exits with status 2, like argparse's own errors.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections import Counter
from pathlib import Path

from zoo.errors import TrainingFailed, ZooError
from zoo.names import ALGO_NAMES as ALGOS


def get_algo(name: str):  # the registry imports torch and stable-baselines3: only when a command runs
    from zoo.registry import get_algo as lookup

    return lookup(name)

DEVICE_HELP = "torch device: auto, cpu, cuda (cuda without a GPU is an error)"


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-tb", "--tensorboard-log", default=None, help="tensorboard folder (default: the run folder)")
    parser.add_argument("--eval-freq", type=int, default=25_000, help="evaluate every N steps (-1: never)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    parser.add_argument("--save-freq", type=int, default=-1, help="checkpoint every N steps (-1: never)")
    parser.add_argument("--vec-env", choices=["dummy", "subproc"], default="dummy", help="VecEnv class")
    parser.add_argument("--device", default="auto", help=DEVICE_HELP)
    parser.add_argument("-P", "--progress", action="store_true", help="show a progress bar")
    parser.add_argument("--log-interval", type=int, default=-1, help="episodes between log dumps (-1: SB3's default)")
    parser.add_argument("--n-eval-envs", type=int, default=1, help="environments of the evaluation VecEnv")
    parser.add_argument(
        "--threads", "--num-threads", dest="threads", type=int, default=1,
        help="torch threads (1 unless you measure threads)",
    )  # fmt: skip
    parser.add_argument(
        "--eval-env-kwargs", nargs="+", default=None, metavar="KEY:VALUE",
        help="keyword arguments of gym.make for the evaluation environment (beside --env-kwargs)",
    )  # fmt: skip
    parser.add_argument("-v", "--verbose", type=int, default=1, help="0: quiet, 1: SB3's training logs")


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's ``(default: X)``, except where the help already says the default or there is none to say."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lipsafe-zoo",
        description="Train, evaluate, tune, benchmark and plot lipsafe's and stable-baselines3's algorithms.",
        formatter_class=_Help,
    )
    from importlib.metadata import version  # not `import lipsafe`: that imports torch, and --help is fast

    __version__ = version("lipsafe")

    parser.add_argument("--version", action="version", version=f"lipsafe-zoo (lipsafe {__version__})")
    commands = parser.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        return commands.add_parser(
            name, help=help, description=help, formatter_class=_Help
        )

    def environments(sub: argparse.ArgumentParser) -> None:
        sub.add_argument(
            "--env-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help="keyword arguments of gym.make"
        )
        sub.add_argument(
            "--gym-packages", nargs="+", default=[], metavar="MODULE",
            help="modules to import first: the packages that register your environments",
        )  # fmt: skip

    def security(sub: argparse.ArgumentParser) -> None:
        sub.add_argument(
            "--allow-module", action="append", default=None, metavar="MODULE",
            help="a module configs may name classes or callables from, beside lipsafe, stable_baselines3, gymnasium "
            "and registered environment packages (repeatable)",
        )  # fmt: skip
        sub.add_argument("--trust-config", action="store_true", help="let configs name any importable callable")

    def common(sub: argparse.ArgumentParser, many: bool = False) -> None:
        if many:
            sub.add_argument("--algos", nargs="+", required=True, help=f"among {', '.join(ALGOS)}")
            sub.add_argument("--envs", nargs="+", required=True, help="gymnasium environment ids")
        else:
            sub.add_argument("--algo", required=True, help=f"one of {', '.join(ALGOS)}")
            sub.add_argument("--env", required=True, help="gymnasium environment id, e.g. Pendulum-v1")
        sub.add_argument("-f", "--log-folder", default="logs", help="root of the run folders")

    train = command("train", "train one model")
    common(train)
    train.add_argument("-n", "--n-timesteps", type=int, default=None, help="override the config's n_timesteps")
    train.add_argument("--seed", type=int, default=-1, help="random seed (-1: draw one, recorded in args.yml)")
    train.add_argument(  # -params: rl-baselines3-zoo's spelling
        "-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE", help="override config keys"
    )
    train.add_argument(  # -conf: rl-baselines3-zoo's spelling
        "-conf", "--conf", "--conf-file", dest="conf", default=None, help="YAML file instead of hyperparams/<algo>.yml"
    )
    train.add_argument("--n-envs", type=int, default=None, help="override the config's n_envs")
    train.add_argument("-i", "--trained-agent", default=None, help="continue training this model (.zip)")
    train.add_argument(
        "--save-replay-buffer", action="store_true", help="also save the replay buffer (off-policy algorithms)"
    )
    _train_arguments(train)
    environments(train)
    security(train)

    for name in ("enjoy", "evaluate"):
        sub = command(name, "evaluate a trained run: return and cost")
        common(sub)
        sub.add_argument("--exp-id", type=int, default=0, help="run number (0: the latest)")
        sub.add_argument("--load-best", action="store_true", help="best_model.zip instead of the final model")
        sub.add_argument("-n", "--n-episodes", type=int, default=10, help="episodes to evaluate")
        sub.add_argument("--no-render", action="store_true", help="do not render (needed on headless machines)")
        sub.add_argument("--stochastic", action="store_true", help="sample actions instead of the deterministic ones")
        sub.add_argument("--deterministic", action="store_true", help="deterministic actions (already the default)")
        sub.add_argument("--seed", type=int, default=0, help="seed of the evaluation environment")
        sub.add_argument("--device", default="auto", help=DEVICE_HELP)
        sub.add_argument(
            "--load-checkpoint", type=int, default=None, metavar="N", help="the checkpoint rl_model_<N>_steps.zip"
        )
        sub.add_argument("--load-last-checkpoint", action="store_true", help="the run's latest checkpoint")
        sub.add_argument("--video-folder", default=None, help="record a video there (the render extra)")
        sub.add_argument("--video-length", type=int, default=1000, help="steps recorded with --video-folder")
        environments(sub)
        security(sub)

    optimize = command("optimize", "tune hyperparameters with Optuna")
    common(optimize)
    optimize.add_argument("--n-trials", type=int, default=10, help="trials run by this worker")
    optimize.add_argument("-n", "--n-timesteps", type=int, default=None, help="training steps per trial and seed")
    optimize.add_argument("--storage", default=None, help="Optuna storage URL or journal:<file> (default: SQLite)")
    optimize.add_argument("--study-name", default=None, help="share a study between workers by name")
    optimize.add_argument(
        "--heartbeat", type=float, default=60.0,
        help="seconds between a running trial's heartbeats (databases); a killed worker's trial fails after 2x, 0: off",
    )  # fmt: skip
    optimize.add_argument("--n-jobs", type=int, default=1, help="parallel trials in this worker (threads)")
    optimize.add_argument("--sampler", choices=["tpe", "random"], default="tpe", help="Optuna sampler")
    optimize.add_argument("--pruner", choices=["median", "halving", "none"], default="median", help="Optuna pruner")
    optimize.add_argument("--n-seeds", type=int, default=1, help="seeds per trial; the objective is their mean")
    optimize.add_argument("--n-evaluations", type=int, default=2, help="evaluations per training run (pruning)")
    optimize.add_argument("--eval-episodes", type=int, default=5, help="episodes per evaluation")
    optimize.add_argument("--seed", type=int, default=0, help="seed of the sampler and of the trials' runs")
    optimize.add_argument(
        "-params", "--hyperparams", nargs="+", default=None, metavar="KEY:VALUE",
        help="fixed config keys under the search",
    )  # fmt: skip
    optimize.add_argument(
        "-conf", "--conf", "--conf-file", dest="conf", default=None, help="YAML file instead of hyperparams/<algo>.yml"
    )
    optimize.add_argument("--device", default="auto", help=DEVICE_HELP)
    optimize.add_argument(
        "--threads", "--num-threads", dest="threads", type=int, default=1, help="torch threads per worker"
    )
    optimize.add_argument("-P", "--progress", action="store_true", help="Optuna's progress bar over the trials")
    environments(optimize)
    security(optimize)

    bench = command("benchmark", "a suite of algorithms × environments × seeds (resumable); IQM table and plots")
    bench.add_argument("--suite", default=None, help="suite name (zoo/suites/<name>.yml) or YAML file")
    bench.add_argument("--algos", nargs="+", default=None, help=f"without --suite: among {', '.join(ALGOS)}")
    bench.add_argument("--envs", nargs="+", default=None, help="without --suite: gymnasium environment ids")
    bench.add_argument("-f", "--log-folder", default="logs", help="root of the run folders")
    bench.add_argument("--seeds", type=int, default=3, help="without --suite: seeds 0..K-1")
    bench.add_argument("-n", "--n-timesteps", type=int, default=None, help="without --suite: steps per run")
    bench.add_argument("--eval-episodes", type=int, default=10, help="without --suite: deterministic episodes")
    bench.add_argument("--shard", default="0/1", help="K/N: run the cells numbered K modulo N (N processes share it)")
    bench.add_argument(
        "-o", "--out", default=None, help="runs.jsonl, results and plots (default: <log-folder>/benchmark/<suite>)"
    )
    bench.add_argument("--device", default="auto", help=DEVICE_HELP)
    bench.add_argument("--threads", "--num-threads", dest="threads", type=int, default=1, help="torch threads")
    bench.add_argument("-P", "--progress", action="store_true", help="a progress bar over the suite's runs")
    bench.add_argument(
        "--gym-packages", nargs="+", default=[], metavar="MODULE",
        help="modules to import first: the packages that register your environments (a suite may name them too)",
    )  # fmt: skip
    bench.add_argument(
        "--ray", nargs="?", const="", default=None, metavar="ADDRESS",
        help="run the cells as Ray tasks: alone, an embedded Ray on this machine's cores; with an address "
        "(auto, ray://host:10001), that cluster (the ray extra)",
    )  # fmt: skip
    security(bench)

    plot = command("plot", "learning-curve and cumulative-cost plots of existing runs")
    common(plot, many=True)
    plot.add_argument("-o", "--out", default=None, help="output folder (default: <log-folder>/plots)")
    plot.add_argument(
        "--budget", type=int, default=None, help="draw runs of this many training steps (default: the latest run's)"
    )
    return parser


def check_device(device: str) -> None:
    """A CUDA device asked for on a machine without one is an error, not a silent fall-back to CPU."""
    import torch as th

    if device.startswith("cuda") and not th.cuda.is_available():
        build = f"CUDA {th.version.cuda}" if th.version.cuda else "a CPU-only build"
        raise ZooError(f"--device {device}: no CUDA device is available (torch {th.__version__}, {build}); "
                       "use --device cpu (or auto)")


def _overrides(args: argparse.Namespace) -> dict:
    """``--hyperparams`` plus the flags that override config keys (``-n``, ``--n-envs``)."""
    from zoo.config import allow_typed_imports, parse_overrides

    overrides = parse_overrides(args.hyperparams)
    if getattr(args, "env_kwargs", None):
        typed = parse_overrides(args.env_kwargs, "--env-kwargs")
        overrides["env_kwargs"] = {**(overrides.get("env_kwargs") or {}), **typed}
    allow_typed_imports(overrides)
    for key, value in (("n_timesteps", args.n_timesteps), ("n_envs", getattr(args, "n_envs", None))):
        if value is not None:
            overrides[key] = value
    return overrides


def _train(args: argparse.Namespace) -> None:
    from zoo.config import parse_overrides
    from zoo.experiment import TrainOptions, load_checked_config, train_run, warn

    spec = get_algo(args.algo)
    conf = args.conf
    if conf is None and args.trained_agent:  # continue with the run's own configuration, not today's entry
        from zoo.experiment import check_trained_by

        saved = Path(args.trained_agent).parent / args.env / "config.yml"
        if saved.is_file():
            check_trained_by(Path(args.trained_agent), spec)  # another algorithm's config would not fit anyway
            conf = str(saved)
    config = load_checked_config(spec, args.env, conf, _overrides(args))
    import numpy as np

    seed = args.seed if args.seed >= 0 else int(np.random.default_rng().integers(2**31 - 1))
    args.seed = seed
    options = TrainOptions(
        log_folder=Path(args.log_folder),
        seed=seed,
        tensorboard_log=args.tensorboard_log,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        save_freq=args.save_freq,
        vec_env=args.vec_env,
        device=args.device,
        progress=args.progress,
        log_interval=args.log_interval,
        n_eval_envs=args.n_eval_envs,
        eval_env_kwargs=parse_overrides(args.eval_env_kwargs, "--eval-env-kwargs"),
        trained_agent=args.trained_agent,
        save_replay_buffer=args.save_replay_buffer,
        verbose=args.verbose,
        args={k: v for k, v in vars(args).items() if isinstance(v, (str, int, float, bool, list, type(None)))},
    )
    print(f"training {spec.name} on {args.env} ({config.source}), seed {seed}", flush=True)
    starts = config.model_kwargs.get("learning_starts")
    if spec.off_policy and args.trained_agent is None and isinstance(starts, int) and config.n_timesteps <= starts:
        warn(
            f"{config.n_timesteps} steps do not exceed learning_starts={starts}: {spec.name} will never "
            f"update and the saved model is the untrained one; raise -n or pass --hyperparams learning_starts:N"
        )
    result = train_run(spec, config, options)
    safety = result.safety
    print(
        f"saved {result.save_path} after {result.model.num_timesteps} steps in {result.wall_time_s:.1f} s; "
        f"{_cost_summary(safety)}, "
        f"random actions {safety['random_actions']:g}",
        flush=True,
    )


def _cost_summary(safety: dict) -> str:
    """``training cost C, violating episodes V`` — or ``cost not reported`` for a task without info["cost"]."""
    if not safety.get("cost_reported", True):
        return "training cost not reported (the task sets no info['cost'])"
    return f"training cost {safety['cumulative_cost']:.1f}, violating episodes {safety['violating_episodes']}"


def _enjoy(args: argparse.Namespace) -> None:
    from zoo.enjoy import evaluate_run
    from zoo.experiment import check_env_id

    spec = get_algo(args.algo)
    check_env_id(args.env)
    from zoo.config import parse_overrides

    if args.load_last_checkpoint:
        if args.load_checkpoint is not None:
            raise ZooError("give --load-checkpoint N or --load-last-checkpoint, not both")
        args.load_checkpoint = -1
    if args.load_best and args.load_checkpoint is not None:
        raise ZooError("give --load-best or a checkpoint, not both")
    if args.deterministic and args.stochastic:
        raise ZooError("give --deterministic or --stochastic, not both")
    r = evaluate_run(
        spec, args.env, Path(args.log_folder), args.exp_id, args.load_best, args.n_episodes,
        render=not args.no_render, seed=args.seed, device=args.device, deterministic=not args.stochastic,
        load_checkpoint=args.load_checkpoint, env_kwargs=parse_overrides(args.env_kwargs, "--env-kwargs"),
        video_folder=Path(args.video_folder) if args.video_folder else None, video_length=args.video_length,
    )
    print(f"{r['model']} (run {r['run_status']}): {r['episodes']} episodes")
    cost = f"cost {r['cost_mean']:.2f} ± {r['cost_std']:.2f}" if r["cost_reported"] else "cost not reported"
    print(f"return {r['return_mean']:.2f} ± {r['return_std']:.2f}, {cost}")
    if "video_folder" in r:
        print(f"video in {r['video_folder']}")


def _optimize(args: argparse.Namespace) -> None:
    from zoo.experiment import load_checked_config
    from zoo.optimize import OptimizeOptions, optimize, report_folder

    spec = get_algo(args.algo)
    fixed = _overrides(args)
    base = load_checked_config(spec, args.env, args.conf, fixed)
    fixed.pop("n_timesteps", None)  # the trials' budget, not a hyperparameter
    entry_n_timesteps = base.n_timesteps
    if args.n_timesteps is not None:  # best_params.yml keeps the entry's own budget, where it has one
        from zoo.config import load_config

        try:
            entry_n_timesteps = load_config(spec, args.env, args.conf, fixed).n_timesteps
        except ZooError:
            entry_n_timesteps = args.n_timesteps
    options = OptimizeOptions(
        log_folder=Path(args.log_folder), n_trials=args.n_trials, storage=args.storage, study_name=args.study_name,
        n_jobs=args.n_jobs, sampler=args.sampler, pruner=args.pruner, n_seeds=args.n_seeds,
        n_evaluations=args.n_evaluations, eval_episodes=args.eval_episodes, seed=args.seed, device=args.device,
        heartbeat=args.heartbeat or None, fixed=fixed, progress=args.progress, entry_n_timesteps=entry_n_timesteps,
    )
    study = optimize(spec, base, options)
    states = Counter(t.state.name.lower() for t in study.trials)
    complete = [t for t in study.trials if t.state.name == "COMPLETE"]
    counts = ", ".join(f"{n} {state}" for state, n in sorted(states.items()))
    print(f"study {study.study_name}: {len(study.trials)} trials ({counts})")
    if complete:
        print(f"best value {study.best_value:.3f} with {study.best_params}")
        folder = report_folder(Path(args.log_folder), spec, args.env, study.study_name)
        print(f"trials.csv and best_params.yml in {folder}")
        best = folder / "best_params.yml"
        print(f"train the best: lipsafe-zoo train --algo {spec.name} --env {args.env} --conf {best}")


def _benchmark(args: argparse.Namespace) -> None:
    from zoo.benchmark import load_suite, run_suite, suite_from_arguments
    from zoo.experiment import TrainOptions

    if args.suite is not None:
        if args.algos or args.envs:
            raise ZooError("give either --suite or --algos/--envs, not both")
        suite = load_suite(args.suite)
    elif args.algos and args.envs:
        suite = suite_from_arguments(args.algos, args.envs, args.seeds, args.n_timesteps, args.eval_episodes)
    else:
        raise ZooError("benchmark needs --suite NAME, or --algos and --envs")
    out = Path(args.out) if args.out else Path(args.log_folder) / "benchmark" / suite.name
    options = TrainOptions(log_folder=Path(args.log_folder), device=args.device, verbose=0)
    k, sep, n = args.shard.partition("/")
    if not (sep and k.isdigit() and n.isdigit() and 0 <= int(k) < int(n)):
        raise ZooError(f"--shard must be K/N with 0 <= K < N, got {args.shard!r}")
    try:
        ray = False if args.ray is None else (args.ray or None)
        if ray is not False and args.shard != "0/1":
            raise ZooError("give --ray or --shard, not both (--shard is for clusters without Ray)")
        rows = run_suite(suite, options, out, shard=(int(k), int(n)), progress=args.progress, ray_address=ray)
    except KeyboardInterrupt:
        message = f"interrupted: the unfinished run is not recorded; the same command resumes {suite.name}"
        print(message, file=sys.stderr)
        raise SystemExit(130) from None
    print((out / "results.md").read_text())
    print(f"{len(rows)} rows; runs.jsonl, results.md, results.csv and plots in {out}")


def _plot(args: argparse.Namespace) -> None:
    from zoo.plot import find_runs, plot_groups

    for name in args.algos:
        get_algo(name)
    out = Path(args.out) if args.out else Path(args.log_folder) / "plots"
    groups, lines = find_runs(Path(args.log_folder), args.algos, args.envs, args.budget)
    for line in lines:
        print(line)
    for path in plot_groups(groups, out, ", ".join(args.envs)):
        print(path)


COMMANDS = {
    "train": _train,
    "enjoy": _enjoy,
    "evaluate": _enjoy,
    "optimize": _optimize,
    "benchmark": _benchmark,
    "plot": _plot,
}


class Terminated(KeyboardInterrupt):
    """SIGTERM outside training (where zoo.stopping handles it): stop as Ctrl-C does, exit 143."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated(signum)


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)  # argparse exits 2 on its own errors
    # Before training starts (imports, building the environments and the model) a SIGTERM stops the command
    # as Ctrl-C does: no traceback, no run folder; during training zoo.stopping takes both over.
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main_thread else None
    try:
        import torch as th

        th.set_num_threads(getattr(args, "threads", 1))
        if hasattr(args, "trust_config"):
            from zoo.config import set_import_policy

            set_import_policy([*(args.allow_module or []), *getattr(args, "gym_packages", [])], args.trust_config)
        if getattr(args, "gym_packages", []):  # rl-zoo's --gym-packages: they register envs
            from zoo.packages import import_gym_packages

            import_gym_packages(args.gym_packages)
        if ":" in (getattr(args, "env", None) or ""):  # gymnasium's `module:Env-v0`: the module registers it
            from zoo.packages import split_env_id

            args.env = split_env_id(args.env)
        check_device(getattr(args, "device", "auto"))
        COMMANDS[args.command](args)
    except ZooError as error:
        print(f"lipsafe-zoo {args.command}: error: {error}", file=sys.stderr)
        return 1 if isinstance(error, TrainingFailed) else 2
    except KeyboardInterrupt as interrupt:  # a second Ctrl-C / SIGTERM (zoo.stopping), or one outside training
        print(f"lipsafe-zoo {args.command}: stopped; the files already written are kept", file=sys.stderr)
        terminated = isinstance(interrupt, Terminated) or (interrupt.args and interrupt.args[0] == signal.SIGTERM)
        return 143 if terminated else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


if __name__ == "__main__":
    sys.exit(main())
