"""A suite's aggregate as Agarwal et al. (2021) report few-run deep-RL results, with scipy and numpy only.
``rliable``, their library, gives the same point estimates and intervals within resampling noise
(``benchmarks/results/rliable_check.md``) but brings arch, statsmodels, seaborn and pandas (< 3 to import),
and takes one (runs × tasks) matrix per algorithm, which a suite with different seed counts per task is not.

- **Normalised score** of a run on a task: ``(R − R_low) / (R_high − R_low)``, ``R_low`` the controller's
  return IQM (the worst algorithm's without a controller) and ``R_high`` the best algorithm's IQM; 0 is
  the controller, 1 the best learner.
- **Aggregate IQM** of an algorithm: the interquartile mean of its normalised scores pooled over tasks,
  with a 95 % *stratified* bootstrap interval (seeds resampled within each task).
- **Performance profile**: the fraction of an algorithm's runs (pooled over tasks) whose normalised score
  exceeds τ, for τ over the scores' range.
- **Probability of improvement** of X over Y: ``P(X > Y)`` over pairs of runs on a task (ties count ½),
  averaged over tasks, with the stratified bootstrap interval.

With fewer than 5 runs per task an interval is little more than the runs' spread: :data:`MIN_SEEDS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from zoo.callbacks import atomic_save

CONTROLLER = "controller"
REFERENCE = "reference"
MIN_SEEDS = 5
RESAMPLES = 2000
DEFAULT_PEER = "td3lag"  # what the probability of improvement compares with where a suite names no peer


def iqm(values: np.ndarray) -> float:
    return float(stats.trim_mean(values, 0.25))


def normalised_scores(runs: list[dict[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """``{algo: {task: scores}}`` for the tasks with at least two algorithms."""
    tasks = sorted({r["env"] for r in runs})
    out: dict[str, dict[str, np.ndarray]] = {}
    for task in tasks:
        here = [r for r in runs if r["env"] == task and r["algo"] != REFERENCE]  # a yardstick, not a learner
        algos = dict.fromkeys(r["algo"] for r in here)
        by_algo = {a: np.array([r["return"] for r in here if r["algo"] == a]) for a in algos}
        if len(by_algo) < 2:
            continue
        centres = {a: iqm(v) for a, v in by_algo.items()}
        low = centres.get(CONTROLLER, min(centres.values()))
        high = max(c for a, c in centres.items() if a != CONTROLLER)
        span = high - low if high != low else 1.0
        for algo, values in by_algo.items():
            out.setdefault(algo, {})[task] = (values - low) / span
    return out


def _stratified(per_task: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {task: v[rng.integers(0, len(v), len(v))] for task, v in per_task.items()}


def aggregate_iqm(per_task: dict[str, np.ndarray], seed: int = 0) -> tuple[float, float, float]:
    """Pooled IQM of normalised scores with its 95 % stratified bootstrap interval."""
    rng = np.random.default_rng(seed)
    point = iqm(np.concatenate(list(per_task.values())))
    draws = [iqm(np.concatenate(list(_stratified(per_task, rng).values()))) for _ in range(RESAMPLES)]
    return point, float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))


def probability_of_improvement(x: dict[str, np.ndarray], y: dict[str, np.ndarray]) -> float:
    """``P(X > Y)`` averaged over the tasks both have (Mann–Whitney's statistic over pairs, ties ½)."""
    values = []
    for task in sorted(set(x) & set(y)):
        a, b = x[task][:, None], y[task][None, :]
        values.append(float(((a > b) + 0.5 * (a == b)).mean()))
    return float(np.mean(values)) if values else float("nan")


def probability_interval(
    x: dict[str, np.ndarray], y: dict[str, np.ndarray], seed: int = 0
) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    point = probability_of_improvement(x, y)
    draws = [probability_of_improvement(_stratified(x, rng), _stratified(y, rng)) for _ in range(RESAMPLES)]
    return point, float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5))


def write_aggregate(runs: list[dict[str, Any]], out_dir: Path, reference: str = DEFAULT_PEER) -> list[str]:
    """The aggregate's markdown lines and its PNGs (``aggregate_iqm.png``, ``performance_profile.png``,
    ``probability_of_improvement.png``) in ``out_dir``; nothing for a suite of fewer than two tasks."""
    scores = normalised_scores(runs)
    tasks = sorted({t for per in scores.values() for t in per})
    if len(tasks) < 2:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = [a for a in scores if a != CONTROLLER]
    fewest = min(len(v) for a in algos for v in scores[a].values())
    label = "95 % stratified bootstrap CI"
    if fewest < MIN_SEEDS:
        label += f" (≤ {fewest} seeds per task: read it as a range)"
    lines = [
        "", f"Aggregate over {len(tasks)} tasks ({', '.join(tasks)}): normalised score 0 = the controller (or the "
        "worst algorithm), 1 = the best algorithm's return IQM on each task; IQM of the pooled scores with a "
        f"{label}; `zoo/statistics.py`.", "",
        "| algorithm | runs per task | aggregate IQM | CI |", "|---|---|---|---|",
    ]  # fmt: skip
    intervals = {}
    for algo in algos:
        point, low, high = intervals[algo] = aggregate_iqm(scores[algo])
        counts = "/".join(sorted({str(len(v)) for v in scores[algo].values()}))
        lines.append(f"| {algo} | {counts} | {point:.2f} | {low:.2f} to {high:.2f} |")
    fig, ax = plt.subplots(figsize=(6, 0.5 + 0.45 * len(algos)))
    for i, algo in enumerate(algos):
        point, low, high = intervals[algo]
        ax.plot([low, high], [i, i], color=f"C{i}", linewidth=6, alpha=0.5)
        ax.plot([point], [i], "k|", markersize=14)
    ax.set_yticks(range(len(algos)), algos)
    ax.set_xlabel("aggregate IQM of normalised scores (95 % stratified bootstrap CI)")
    fig.tight_layout()
    atomic_save(lambda tmp: fig.savefig(tmp, dpi=100, format="png"), out_dir / "aggregate_iqm.png")
    plt.close(fig)
    pooled = {a: np.concatenate(list(scores[a].values())) for a in algos}
    grid = np.linspace(min(v.min() for v in pooled.values()), max(v.max() for v in pooled.values()), 101)
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, algo in enumerate(algos):
        ax.plot(grid, [(pooled[algo] > tau).mean() for tau in grid], color=f"C{i}", label=algo)
    ax.set_xlabel("normalised score τ")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_save(lambda tmp: fig.savefig(tmp, dpi=100, format="png"), out_dir / "performance_profile.png")
    plt.close(fig)
    images = ["aggregate_iqm.png", "performance_profile.png"]
    if reference in scores:
        others = [a for a in algos if a != reference]
        lines += ["", f"Probability of improvement over {reference} (`P(X > {reference})` over pairs of runs, "
                  "averaged over tasks; 0.5 = no difference):", "",
                  f"| algorithm | P(X > {reference}) | CI |", "|---|---|---|"]  # fmt: skip
        fig, ax = plt.subplots(figsize=(6, 0.5 + 0.45 * max(len(others), 1)))
        for i, algo in enumerate(others):
            point, low, high = probability_interval(scores[algo], scores[reference])
            lines.append(f"| {algo} | {point:.2f} | {low:.2f} to {high:.2f} |")
            ax.plot([low, high], [i, i], color=f"C{i}", linewidth=6, alpha=0.5)
            ax.plot([point], [i], "k|", markersize=14)
        ax.axvline(0.5, color="grey", linestyle=":")
        ax.set_yticks(range(len(others)), others)
        ax.set_xlabel(f"P(X > {reference}) (95 % stratified bootstrap CI)")
        fig.tight_layout()
        atomic_save(lambda tmp: fig.savefig(tmp, dpi=100, format="png"), out_dir / "probability_of_improvement.png")
        plt.close(fig)
        images.append("probability_of_improvement.png")
    return [*lines, "", *(f"![{Path(name).stem}]({name})" for name in images)]
