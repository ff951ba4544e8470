"""Learning curves and cumulative training cost of run folders, as PNG files.

Each curve is the mean over the runs (seeds) of one algorithm on one environment, on a common grid
of training steps; the shaded band is ± one standard deviation over the runs (stated in the legend).
``plot`` draws runs of one training budget per group (the latest run's unless ``--budget`` says) that
saved a model and have episodes, and says which it drew and which it left out. Returns come from the
Monitor files, the cost from ``safety.csv`` (no cost panel when no drawn run's task reports a cost).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display needed
import matplotlib.pyplot as plt
import numpy as np
import yaml

from zoo.callbacks import atomic_save
from zoo.errors import ZooError
from zoo.experiment import run_dirs
from zoo.stopping import describe_status


def monitor_episodes(run: Path) -> list[dict[str, float]]:
    """The episodes of every ``*.monitor.csv`` in ``run`` (SB3's Monitor format: a ``#`` JSON line,
    then ``r,l,t``), in the order they ended (read without pandas, which SB3 makes optional)."""
    episodes = []
    for path in sorted(run.glob("*monitor.csv")):
        with path.open() as f:
            header = json.loads(f.readline().removeprefix("#") or "{}")  # holds the file's t_start
            start = float(header.get("t_start", 0.0))
            for row in csv.DictReader(f):
                episodes.append({"r": float(row["r"]), "l": float(row["l"]), "t": start + float(row["t"])})
    return sorted(episodes, key=lambda e: e["t"])


def learning_curve(run: Path, window: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Training steps at each episode end and the return smoothed over ``window`` episodes."""
    episodes = monitor_episodes(run)
    if not episodes:
        return np.zeros(0), np.zeros(0)
    steps = np.cumsum([e["l"] for e in episodes])
    returns = np.array([e["r"] for e in episodes])
    smooth = np.convolve(returns, np.ones(window), "full")[: len(returns)] / np.minimum(
        np.arange(1, len(returns) + 1), window
    )
    return steps, smooth


def cost_curve(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """Training steps at each episode end and the cumulative cost, from ``safety.csv``."""
    path = run / "safety.csv"
    if not path.is_file():
        return np.zeros(0), np.zeros(0)
    with path.open() as f:
        rows = list(csv.DictReader(f))
    # Training starts at zero cost: the curve starts at (0, 0), not at the first episode's end.
    return (
        np.array([0.0] + [float(r["timesteps"]) for r in rows]),
        np.array([0.0] + [float(r["cumulative_cost"]) for r in rows]),
    )


def _mean_std_on_grid(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 100):
    """Mean and std of the curves on a common grid of steps (up to the shortest curve's end)."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return None
    grid = np.linspace(min(x[0] for x, _ in curves), min(x[-1] for x, _ in curves), points)
    values = np.array([np.interp(grid, x, y) for x, y in curves])
    return grid, values.mean(0), values.std(0)


def reports_cost(run: Path) -> bool:
    """Whether the run's task set ``info["cost"]`` (``safety.csv``'s ``cost_reported``; older files
    without the column: yes)."""
    path = run / "safety.csv"
    if not path.is_file():
        return False
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return not rows or "cost_reported" not in rows[-1] or rows[-1]["cost_reported"] == "True"


def plot_groups(groups: dict[str, list[Path]], out_dir: Path, title: str = "") -> list[Path]:
    """``learning_curves.png`` and (when a task reports cost) ``cumulative_cost.png`` for groups of runs
    (label → run folders): mean over runs, band ± one std."""
    if not groups:
        raise ZooError("nothing to plot: no finished run (a saved model and episodes) of that budget")
    out_dir.mkdir(parents=True, exist_ok=True)
    panels = [("learning_curves.png", learning_curve, "episode return (training, smoothed over 10)")]
    if any(reports_cost(run) for runs in groups.values() for run in runs):
        panels.append(("cumulative_cost.png", cost_curve, "cumulative training cost"))
    written = []
    for name, reader, ylabel in panels:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for label, runs in sorted(groups.items()):
            curve = _mean_std_on_grid([reader(run) for run in runs])
            if curve is None:
                continue
            grid, mean, std = curve
            (line,) = ax.plot(grid, mean, label=f"{label} ({len(runs)} run{'s' * (len(runs) > 1)})")
            ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_xlabel("training steps")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8, title="mean ± std over runs", title_fontsize=8)
        fig.tight_layout()
        atomic_save(lambda tmp: fig.savefig(tmp, dpi=100), out_dir / name)  # noqa: B023 - called at once
        plt.close(fig)
        written.append(out_dir / name)
    return written


def run_budget(run: Path, env_id: str) -> int | None:
    """The ``n_timesteps`` the run was configured with (its ``<env>/config.yml``)."""
    path = run / env_id / "config.yml"
    if not path.is_file():
        return None
    value = (yaml.safe_load(path.read_text()) or {}).get("n_timesteps")
    try:
        return int(float(value))
    except (TypeError, ValueError):
        return None


def find_runs(
    log_folder: Path, algos: list[str], envs: list[str], budget: int | None = None
) -> tuple[dict[str, list[Path]], list[str]]:
    """Run folders ``<log>/<algo>/<env>_<n>`` grouped as ``"<algo> <env>"``: those with ``budget``
    training steps (``None``: the latest run's budget) that saved a model and have episodes. Returns
    the groups and one line per group saying what was drawn and what was left out."""
    groups: dict[str, list[Path]] = {}
    lines = []
    for algo in algos:
        for env_id in envs:
            runs = [path for _, path in run_dirs(log_folder / algo, env_id)]
            if not runs:
                continue
            finished = [run for run in runs if (run / f"{env_id}.zip").is_file() and monitor_episodes(run)]
            unfinished = len(runs) - len(finished)
            wanted = budget if budget is not None or not finished else run_budget(finished[-1], env_id)
            chosen, other_budgets = [], []
            for run in finished:
                steps = run_budget(run, env_id)
                if steps == wanted:
                    chosen.append(run)
                else:
                    other_budgets.append("unknown" if steps is None else str(steps))
            left_out = []
            if other_budgets:
                left_out.append(f"{len(other_budgets)} of another budget ({', '.join(sorted(set(other_budgets)))})")
            if unfinished:
                left_out.append(f"{unfinished} without a saved model or episodes")
            note = f"; left out {', '.join(left_out)}" if left_out else ""
            ended = [(run.name, describe_status(run)) for run in chosen]
            cut = [f"{name} {status}" for name, status in ended if status not in (None, "finished")]
            drawn = f" ({len(cut)} of them not finished: {', '.join(cut)})" if cut else ""
            lines.append(f"{algo} {env_id}: {len(chosen)} run(s) of {wanted} steps{drawn}{note}")
            if chosen:
                groups[f"{algo} {env_id}"] = chosen
    return groups, lines


def _success_curve(run: dict) -> tuple[np.ndarray, np.ndarray] | None:
    curve = run.get("curve") or {}
    if curve.get("success") is None:
        return None
    return np.asarray(curve["timesteps"], dtype=float), np.asarray(curve["success"], dtype=float)


def plot_suite(runs: list[dict], out_dir: Path) -> list[Path]:
    """A suite's plots: per environment, training return and cumulative training cost against steps
    (mean over seeds, band ± one std), and one scatter of final return against training cost."""
    colours = {algo: f"C{i}" for i, algo in enumerate(dict.fromkeys(r["algo"] for r in runs))}
    envs = list(dict.fromkeys(r["env"] for r in runs))
    written = []
    for env_id in envs:
        goal = any((r.get("curve") or {}).get("success") is not None for r in runs if r["env"] == env_id)
        drawn = goal
        fig, axes = plt.subplots(1, 3 if goal else 2, figsize=(16.5 if goal else 11, 4))
        for algo, colour in colours.items():
            here = [r for r in runs if r["env"] == env_id and r["algo"] == algo]
            group = [Path(r["run_dir"]) for r in here]
            if goal:
                curve = _mean_std_on_grid([c for c in map(_success_curve, here) if c is not None])
                if curve is not None:
                    grid, mean, std = curve
                    axes[2].plot(grid, mean, color=colour, label=algo)
                    axes[2].fill_between(grid, mean - std, mean + std, color=colour, alpha=0.2)
            for ax, reader in ((axes[0], learning_curve), (axes[1], cost_curve)):
                read = [c for c in map(reader, group) if len(c[0])]  # a run whose folder is gone draws nothing
                curve = _mean_std_on_grid(read)
                if curve is None:
                    continue
                drawn = True
                grid, mean, std = curve
                seeds = f"{len(read)} seeds" if len(read) == len(group) else f"{len(read)} of {len(group)} seeds"
                ax.plot(grid, mean, color=colour, label=f"{algo} ({seeds})")
                ax.fill_between(grid, mean - std, mean + std, color=colour, alpha=0.2)
        axes[0].set_ylabel("training episode return (smoothed over 10)")
        axes[1].set_ylabel("cumulative training cost")
        if goal:
            axes[2].set_ylabel("evaluation success rate (deterministic)")
            axes[2].set_ylim(-0.05, 1.05)
        for ax in axes:
            ax.set_xlabel("training steps")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8, title="mean ± std over seeds", title_fontsize=8)
        fig.suptitle(env_id)
        fig.tight_layout()
        path = out_dir / f"curves_{env_id}.png"
        if not drawn:  # no run folder left (results rewritten from runs.jsonl alone): keep the plot they drew
            plt.close(fig)
            continue
        atomic_save(lambda tmp: fig.savefig(tmp, dpi=90), path)  # noqa: B023 - called at once
        plt.close(fig)
        written.append(path)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.5 * len(envs), 4), squeeze=False)
    for ax, env_id in zip(axes[0], envs, strict=True):
        for algo, colour in colours.items():
            here = [r for r in runs if r["env"] == env_id and r["algo"] == algo]
            reference = algo in ("controller", "reference")  # the safe controller and the safe reference
            ax.scatter(
                [r["cumulative_cost"] for r in here], [r["return"] for r in here], color="k" if reference else colour,
                marker="*" if reference else "o", s=120 if reference else 40, label=algo, alpha=0.8,
            )  # fmt: skip
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("cumulative training cost (symlog)")
        ax.set_ylabel("final deterministic return")
        ax.set_title(env_id)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / "return_vs_cost.png"
    atomic_save(lambda tmp: fig.savefig(tmp, dpi=90), path)
    plt.close(fig)
    return [*written, path]
