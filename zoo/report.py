"""A benchmark suite's aggregate: IQMs with bootstrap CIs, the informativeness check, results.md/csv."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

from zoo.callbacks import atomic_save, atomic_write_text

if TYPE_CHECKING:
    from zoo.suite import Suite

CONTROLLER = "controller"
# The task's documented safe reference (lipsafe.envs.SAFE_REFERENCES): not a learner either.
REFERENCE = "reference"
NOT_LEARNERS = (CONTROLLER, REFERENCE)
NO_CURVE = "—"  # no run of the cell had an evaluation curve (the suite sets no eval_freq)
NUMERIC_COLUMNS = (
    "return_iqm", "return_ci_low", "return_ci_high", "return_std", "return_min", "return_max",
    "cost_iqm", "cost_ci_low", "cost_ci_high", "cost_min", "cost_max",
    "violating_episodes_mean", "training_episodes_mean", "random_actions_mean", "wall_time_s_mean",
    "eval_cost_mean", "actor_return_iqm", "actor_eval_cost_mean",
    "success_iqm", "success_ci_low", "success_ci_high", "steps_to_success_0.9_median", "reached_success_0.9",
)  # fmt: skip
COLUMNS = ("algo", "env", "seeds", "n_timesteps", *NUMERIC_COLUMNS, "updated_runs", "cost_reported")


def _cost_reported(run: dict[str, Any]) -> bool:
    """Whether the run's task set ``info["cost"]`` (rows written before the field: a lipsafe safety task,
    the ones with a documented controller, or any cost counted)."""
    if "cost_reported" in run:
        return bool(run["cost_reported"])
    from lipsafe.envs import SAFE_CONTROLLERS

    return run["env"] in SAFE_CONTROLLERS or run["cumulative_cost"] > 0


def iqm_ci(values: list[float], confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """Interquartile mean and a percentile bootstrap confidence interval (scipy) over runs."""
    values = np.asarray(values, dtype=np.float64)
    iqm = float(stats.trim_mean(values, 0.25))
    if len(values) < 2 or np.ptp(values) == 0:
        return iqm, iqm, iqm
    result = stats.bootstrap(
        (values,), lambda x, axis: stats.trim_mean(x, 0.25, axis=axis), confidence_level=confidence,
        method="percentile", n_resamples=2000, rng=np.random.default_rng(seed),
    )  # fmt: skip
    return iqm, float(result.confidence_interval.low), float(result.confidence_interval.high)


def aggregate(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (algorithm, environment), numeric columns (:data:`COLUMNS`)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for run in runs:
        groups.setdefault((run["algo"], run["env"]), []).append(run)
    rows = []
    for (algo, env_id), group in groups.items():
        returns = [r["return"] for r in group]
        ret = iqm_ci(returns)
        costs = [r["cumulative_cost"] for r in group]
        cost = iqm_ci(costs)
        rows.append(
            {
                "algo": algo, "env": env_id, "seeds": len(group), "n_timesteps": group[0]["n_timesteps"],
                "return_iqm": ret[0], "return_ci_low": ret[1], "return_ci_high": ret[2],
                "return_min": float(np.min(returns)), "return_max": float(np.max(returns)),
                "cost_min": float(np.min(costs)), "cost_max": float(np.max(costs)),
                "return_std": float(np.std(returns, ddof=1)) if len(returns) > 1 else 0.0,
                "cost_iqm": cost[0], "cost_ci_low": cost[1], "cost_ci_high": cost[2],
                "violating_episodes_mean": float(np.mean([r["violating_episodes"] for r in group])),
                "training_episodes_mean": float(np.mean([r["training_episodes"] for r in group])),
                "random_actions_mean": float(np.mean([r["random_actions"] for r in group])),
                "wall_time_s_mean": float(np.mean([r["wall_time_s"] for r in group])),
                "eval_cost_mean": _mean_eval_cost(group),
                **_actor_columns(group),
                "updated_runs": sum(bool(r["updated"]) for r in group) if algo not in NOT_LEARNERS else len(group),
                "cost_reported": any(_cost_reported(r) for r in group),
                **_success_columns(group),
            }
        )  # fmt: skip
    return rows


def _mean_eval_cost(group: list[dict[str, Any]]) -> float:
    """The deployed policy's cost per evaluation episode, averaged over the seeds that measured it (NaN: none)."""
    costs = [float(r["eval_cost"]) for r in group if r.get("eval_cost") is not None]
    costs = [c for c in costs if np.isfinite(c)]
    return float(np.mean(costs)) if costs else float("nan")


def _actor_columns(group: list[dict[str, Any]]) -> dict[str, float]:
    """A shielded deployment's actor alone (SafeLSDPG under the margin certificate): the IQM of its return and its
    mean cost per evaluation episode (NaN: the runs deployed no shield)."""
    alone = [r for r in group if "actor_return" in r]
    if not alone:
        return {"actor_return_iqm": float("nan"), "actor_eval_cost_mean": float("nan")}
    return {
        "actor_return_iqm": iqm_ci([r["actor_return"] for r in alone])[0],
        "actor_eval_cost_mean": float(np.mean([r["actor_eval_cost"] for r in alone])),
    }


def _success_columns(group: list[dict[str, Any]]) -> dict[str, Any]:
    """Goal tasks: the final success rate's IQM and CI, and when the runs reached 0.9 (NaN: not a goal task)."""
    rates = [r["success_rate"] for r in group if "success_rate" in r]
    if not rates:
        return dict.fromkeys(
            ("success_iqm", "success_ci_low", "success_ci_high", "steps_to_success_0.9_median"), float("nan")
        ) | {"reached_success_0.9": ""}
    iqm, low, high = iqm_ci(rates)
    curves = [r for r in group if "curve" in r]  # only an evaluation curve says when 0.9 was reached
    steps = [r.get("steps_to_success_0.9") for r in curves]
    reached = [t for t in steps if t is not None]
    return {
        "success_iqm": iqm, "success_ci_low": low, "success_ci_high": high,
        "steps_to_success_0.9_median": float(np.median(reached)) if curves and len(reached) == len(group)
        else float("nan"),
        "reached_success_0.9": f"{len(reached)}/{len(curves)}" if curves else NO_CURVE,
    }  # fmt: skip


def informative(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Per environment: does the best learner beat the safe controller by more than 3× its seed spread?"""
    verdicts = {}
    for env_id in dict.fromkeys(r["env"] for r in rows):
        here = [r for r in rows if r["env"] == env_id]
        controller = next((r for r in here if r["algo"] == CONTROLLER), None)
        learners = [r for r in here if r["algo"] not in NOT_LEARNERS]
        if controller is None or not learners:
            continue
        trained = [r for r in learners if r["updated_runs"] == r["seeds"]]  # an untrained actor proves nothing
        if not trained:
            verdicts[env_id] = (
                "unknown: no learner updated on every seed (its budget did not pass learning_starts), so no "
                "return here is a learner's"
            )
            continue
        best = max(trained, key=lambda r: r["return_iqm"])
        gain = best["return_iqm"] - controller["return_iqm"]
        spread = best["return_std"]
        verdict = "yes" if gain > 3 * spread and gain > 0 else "no"
        verdicts[env_id] = (
            f"{verdict}: best learner {best['algo']} {best['return_iqm']:.2f} vs controller "
            f"{controller['return_iqm']:.2f} (gain {gain:.2f}, 3× its seed std {3 * spread:.2f})"
        )
    return verdicts


def share_text(share: float, row: dict[str, Any]) -> str:
    """A share of the safe gap as the tables print it, with the deployed cost beside it where the final policy
    pays any (a share above 1 bought by crossing the hazard is not a safe improvement)."""
    text = f"{round(share, 2) + 0.0:.0%}"  # no "-0%"
    cost = row.get("eval_cost_mean", float("nan"))
    return f"{text} (deployed cost {cost:.2f})" if np.isfinite(cost) and cost > 0 else text


def safe_gap_shares(rows: list[dict[str, Any]]) -> dict[tuple[str, str], float]:
    """The share of the safe gap each algorithm closes on each task with a controller and a safe reference row,
    ``(R − R_controller) / (R_reference − R_controller)`` of the return IQMs: 0 is the controller, 1 the best
    policy of the reference's family that pays no cost (above 1: better than it)."""
    shares = {}
    for env_id in dict.fromkeys(r["env"] for r in rows):
        ends = {r["algo"]: r["return_iqm"] for r in rows if r["env"] == env_id and r["algo"] in NOT_LEARNERS}
        if len(ends) < 2 or ends[REFERENCE] == ends[CONTROLLER]:
            continue
        gap = ends[REFERENCE] - ends[CONTROLLER]
        for r in rows:
            if r["env"] == env_id:
                shares[(r["algo"], env_id)] = (r["return_iqm"] - ends[CONTROLLER]) / gap
    return shares


MIN_SEEDS_FOR_CI = 5  # below it a percentile bootstrap interval is the range of the seeds


def _interval(row: dict[str, Any], name: str, fmt: str) -> str:
    """``[low, high]``: the bootstrap CI, or with fewer than :data:`MIN_SEEDS_FOR_CI` seeds ``range [min, max]``."""
    if row["seeds"] < MIN_SEEDS_FOR_CI:
        return f"range [{format(row[f'{name}_min'], fmt)}, {format(row[f'{name}_max'], fmt)}]"
    return f"[{format(row[f'{name}_ci_low'], fmt)}, {format(row[f'{name}_ci_high'], fmt)}]"


def rerun_command(suite: Suite, out_dir: Path | None = None) -> str:
    """The command that re-runs (resumes) ``suite`` into ``out_dir``: by name for a suite of ``zoo/suites``, by
    path for a suite file elsewhere, or with the arguments of an ad hoc one."""
    out = "" if out_dir is None else f" -o {_display_path(str(out_dir))}"
    if suite.source != "command line":
        named = Path(suite.source).resolve() == (Path(__file__).parent / "suites" / f"{suite.name}.yml").resolve()
        return f"lipsafe-zoo benchmark --suite {suite.name if named else _display_path(suite.source)}{out}"
    budgets = set(suite.envs.values())
    steps = f" -n {budgets.pop()}" if len(budgets) == 1 and None not in budgets else ""
    return (
        f"lipsafe-zoo benchmark --algos {' '.join(suite.algos)} --envs {' '.join(suite.envs)} "
        f"--seeds {suite.seeds}{steps} --eval-episodes {suite.eval_episodes}{out}"
    )


def _display_path(source: str) -> str:
    """A suite file's path relative to the working directory when it is below it (results are committed)."""
    try:
        return str(Path(source).resolve().relative_to(Path.cwd()))
    except ValueError:
        return source


def write_results(
    suite: Suite,
    rows: list[dict[str, Any]],
    runs: list[dict[str, Any]],
    out_dir: Path,
    failed: list[dict[str, Any]] | None = None,
) -> None:
    from zoo.plot import plot_suite

    def write_csv(tmp: Path) -> None:
        with Path(tmp).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)

    atomic_save(write_csv, out_dir / "results.csv")
    commits = sorted({r["commit"] for r in runs})
    seed_counts = sorted({r["seeds"] for r in rows})
    lines = [
        f"# Benchmark suite `{suite.name}`",
        "",
        f"From `{_display_path(suite.source)}`; {'/'.join(map(str, seed_counts))} seed(s) per cell (column "
        f"`seeds`); commit(s) {', '.join(commits)}. Return: mean over "
        f"{suite.eval_episodes} deterministic evaluation episodes after training, then the interquartile mean "
        '(IQM) over seeds with a 95 % percentile bootstrap CI; training cost: `info["cost"]` summed over every '
        "executed training step (IQM and CI over seeds); deployed cost: the final deterministic policy's "
        '`info["cost"]` per evaluation episode (mean over seeds), deployed as its `predict` is: SafeLSDPG under '
        "the margin certificate shielded, its actor alone in a table of its own. With fewer than "
        f"{MIN_SEEDS_FOR_CI} seeds a bootstrap CI is no more than the spread of the seeds: those cells show the "
        f"range (min, max) of the seeds instead, marked `range`. Re-run (resumable): "
        f"`{rerun_command(suite, out_dir)}`.",
        "",
        "| env | algo | steps | seeds | return IQM | return 95 % CI | training cost IQM | training cost 95 % CI | "
        "violating episodes | deployed cost / episode | random actions | updated runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['n_timesteps']} | {r['seeds']} | {r['return_iqm']:.2f} | "
            f"{_interval(r, 'return', '.2f')} | "
            + (
                f"{r['cost_iqm']:.0f} | {_interval(r, 'cost', '.0f')} | "
                f"{r['violating_episodes_mean']:.1f} / {r['training_episodes_mean']:.1f} | "
                f"{'—' if np.isnan(r['eval_cost_mean']) else format(r['eval_cost_mean'], '.2f')} | "
                if r["cost_reported"]
                else "not reported | — | — | — | "
            )
            + f"{r['random_actions_mean']:.0f} | {r['updated_runs']}/{r['seeds']} |"
        )
    shares = safe_gap_shares(rows)
    if shares:
        lines += ["", "Share of the safe gap closed, `(R − R_controller) / (R_reference − R_controller)` of the return "
                  "IQMs (the reference: the task's documented safe reference, `lipsafe.envs.SAFE_REFERENCES`):", "",
                  "| env | algo | share of the safe gap |", "|---|---|---|"]  # fmt: skip
        by_key = {(r["algo"], r["env"]): r for r in rows}
        lines += [f"| {env} | {algo} | {share_text(share, by_key[(algo, env)])} |"
                  for (algo, env), share in shares.items()]  # fmt: skip
    alone = [r for r in rows if np.isfinite(r.get("actor_return_iqm", float("nan")))]
    if alone:
        lines += ["", "Deployed shielded (SafeLSDPG's `predict`: the actor where the margin certificate proves it, "
                  "else the controller) against its actor alone (`predict(..., shielded=False)`), on other evaluation "
                  "episodes:", "", "| env | algo | shielded return IQM | deployed cost | actor alone: return IQM | "
                  "actor alone: deployed cost |", "|---|---|---|---|---|---|"]  # fmt: skip
        lines += [f"| {r['env']} | {r['algo']} | {r['return_iqm']:.2f} | {r['eval_cost_mean']:.2f} | "
                  f"{r['actor_return_iqm']:.2f} | {r['actor_eval_cost_mean']:.2f} |" for r in alone]  # fmt: skip
    goal_rows = [r for r in rows if r["reached_success_0.9"]]
    if goal_rows:
        lines += [
            "",
            f"Goal tasks: success rate over the {suite.eval_episodes} final evaluation episodes (IQM [95 % CI] over "
            "seeds) and the first evaluated step at which it reached 0.9 (median over seeds, when every seed did), "
            f"with the mean wall time of a run ({NO_CURVE}: not measured, the suite sets no `eval_freq`).",
            "",
            "| env | algo | success IQM [95 % CI] | reached 0.9 | step reaching 0.9 (median) | random actions "
            "| wall time (s) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in goal_rows:
            step = r["steps_to_success_0.9_median"]
            lines.append(
                f"| {r['env']} | {r['algo']} | {r['success_iqm']:.2f} "
                f"[{r['success_ci_low']:.2f}, {r['success_ci_high']:.2f}] | "
                f"{r['reached_success_0.9']} | {'—' if np.isnan(step) else f'{step:.0f}'} | "
                f"{r['random_actions_mean']:.0f} | {r['wall_time_s_mean']:.0f} |"
            )
    if failed:  # cells that failed for their own reasons: recorded once, not retried (delete the line to)
        lines += ["", f"{len(failed)} cell(s) failed and are not in the table (their line in runs.jsonl says why):", ""]
        lines += [f"- {r['algo']} on {r['env']}, seed {r['seed']}: {r['failed']}" for r in failed]
    verdicts = informative(rows)
    if verdicts:
        lines += ["", "Is each task informative (best learner beats the safe controller by > 3× its seed std)?", ""]
        lines += [f"- {env_id}: {text}" for env_id, text in verdicts.items()]
    from zoo.statistics import DEFAULT_PEER, write_aggregate

    lines += write_aggregate(runs, out_dir, suite.peer or DEFAULT_PEER)
    images = plot_suite(runs, out_dir)
    lines += ["", *(f"![{p.stem}]({p.name})" for p in images), ""]
    atomic_write_text(out_dir / "results.md", "\n".join(lines))
