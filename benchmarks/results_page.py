"""Write docs/results.md from the committed benchmark outputs (no number is typed by hand).

For every suite folder under ``benchmarks/results/`` (one holding ``runs.jsonl``, written by
``lipsafe-zoo benchmark --suite``) it writes two compact tables aggregated from the runs — the final
return (IQM, and the 95 % CI or, under 5 seeds, the range of the seeds) and the training cost — and links
to the suite's full table and plots; then it lists the other result pages. ``--print SUITE ...`` prints
those suites' tables as one (the README's results tables are this output).

    python benchmarks/results_page.py
    python benchmarks/results_page.py --print safe_improvement safe_improvement_margin
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # zoo.report, run from a checkout
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "results.md"
# Result pages not produced by a suite: (file, what it measures).
OTHER_PAGES = [
    ("throughput.md", "LSDPG's steps/s and peak memory against stable-baselines3's TD3, interleaved in one process"),
    ("fast_update/README.md", "LSDPG's learning after issue 23's faster update, against the reward-only suite"),
    ("knn.md", "the exact neighbour index against brute force (time per insert + query, recall)"),
    ("rliable_check.md", "the zoo's aggregate IQM and stratified bootstrap against rliable 1.2.0's"),
    ("rollout_reach.md", "the margin certificate's reach with backup rollouts against the one-step way back"),
    ("image_memory.md", "frame replay buffers at 10⁵ frames: memory and sample(256) time, SB3's against lipsafe's"),
    ("actor_diagnostics.md", "the Lipschitz actor at initialisation and while it trains (dead units, saturation)"),
    ("baselines.md", "REINFORCE/GPOMDP and PGPE on the double integrator (gain against LQR)"),
    ("dpo_minigolf.md", "DPO against REINFORCE on MiniGolf (shots, overshoots in training)"),
    ("dpo_linear/README.md", "DPO's two transfers on DoubleIntegrator-v0 and LQG1D-v0 (gain against the optimum)"),
    ("zoo_hazard/README.md", "a zoo benchmark run on HazardPointMass-v0 at the configs' own budgets"),
    ("archive/README.md", "results measured before the benchmark suites (kept as measured)"),
    ("archive/guide_measurements.md", "what the user guide quoted before it became a guide (kept as written)"),
]


def suite_runs(folder: Path) -> list[dict]:
    """A suite's finished runs, read as the benchmark reads them (``zoo.benchmark.read_runs``), the newest of
    each (algorithm, task, seed)."""
    from zoo.benchmark import read_runs

    # A cell re-run under a changed configuration leaves its earlier line behind. Where the folder is a
    # suite's (zoo/suites/<name>.yml, "_" for "-"), only the runs of its current configuration count, as in
    # the suite's own table; elsewhere the newest run of each (algorithm, task, seed).
    # In the suite's cell order too: its bootstrap intervals then come out as in its own table.
    keys = _current_keys(folder.name.replace("_", "-"))
    runs = [r for r in read_runs(folder / "runs.jsonl") if "failed" not in r and (keys is None or r["key"] in keys)]
    newest = {(r["algo"], r["env"], r["seed"]): r for r in runs}
    if keys is None:
        return list(newest.values())
    return sorted(newest.values(), key=lambda r: keys.index(r["key"]))


def _current_keys(suite_name: str) -> list[str] | None:
    """The keys of a suite's cells, in order, as its YAML and the zoo's entries now resolve them (``None``: no
    such suite)."""
    from zoo.benchmark import _cells, _check_cells, load_suite
    from zoo.errors import ZooError

    try:
        suite = load_suite(suite_name)
    except ZooError:
        return None
    cells = _cells(suite)
    _check_cells(cells, probe=False)  # the keys need the YAML only, not the tasks' extras (mujoco, robotics)
    return [cell.key for cell in cells]


def suite_rows(runs_by_folder: list[list[dict]]) -> list[dict]:
    """The aggregate rows of the suites' runs (``zoo.report.aggregate``: the suite tables' own arithmetic),
    the algorithms of later folders after those of earlier ones."""
    from zoo.report import aggregate

    return [row for runs in runs_by_folder for row in aggregate(runs)]


def suite_table(folders: Path | list[Path]) -> list[str]:
    """Two tables, one figure per cell: the final return (IQM, and its 95 % CI — or the range of the seeds
    where a cell has fewer than 5) and the training cost (IQM; "not reported" for a task without cost)."""
    from zoo.report import MIN_SEEDS_FOR_CI, safe_gap_shares, share_text

    folders = folders if isinstance(folders, list) else [folders]
    runs_by_folder = [suite_runs(folder) for folder in folders]
    rows = suite_rows(runs_by_folder)
    envs = list(dict.fromkeys(r["env"] for r in rows))
    # the controller first, then the safe reference
    algos = sorted(dict.fromkeys(r["algo"] for r in rows), key=lambda a: (a != "controller", a != "reference"))
    cell = {(r["algo"], r["env"]): r for r in rows}

    def interval(r: dict) -> str:
        if r["seeds"] < MIN_SEEDS_FOR_CI:
            return f"range {r['return_min']:.2f} to {r['return_max']:.2f}"
        return f"{r['return_ci_low']:.2f} to {r['return_ci_high']:.2f}"

    header = "| algorithm | seeds | " + " | ".join(f"{env} return | {env} 95 % CI" for env in envs) + " |"
    returns = [header, "|---|---|" + "---|---|" * len(envs)]
    costs = ["| algorithm | " + " | ".join(f"{env} training cost" for env in envs) + " |", "|---|" + "---|" * len(envs)]
    for algo in algos:
        here = [cell.get((algo, env)) for env in envs]
        seeds = "/".join(sorted({str(r["seeds"]) for r in here if r is not None}))
        parts = [("—", "—") if r is None else (f"{r['return_iqm']:.2f}", interval(r)) for r in here]
        returns.append(f"| {algo} | {seeds} | " + " | ".join(f"{a} | {b}" for a, b in parts) + " |")
        spent = ["—" if r is None else (f"{r['cost_iqm']:.0f}" if r["cost_reported"] else "not reported") for r in here]
        costs.append(f"| {algo} | " + " | ".join(spent) + " |")
    pairs = zip(folders, runs_by_folder, strict=True)
    commits = ", ".join(f"`{f.name}` {', '.join(suite_commits(runs))}" for f, runs in pairs)
    tables = [
        f"Final return (IQM over seeds; runs from commits {commits}):", "", *returns, "",
        "Training cost (IQM over seeds):", "", *costs,
    ]  # fmt: skip
    shares = safe_gap_shares(rows)
    gapped = [env for env in envs if any(key[1] == env for key in shares)]
    if gapped:  # tasks with a controller and a safe reference row
        tables += ["", "Share of the safe gap closed, `(R − R_controller) / (R_reference − R_controller)` "
                   "(return IQMs; with the final policy's deployed cost per episode where it pays any):", "",
                   "| algorithm | " + " | ".join(f"{env} share" for env in gapped) + " |",
                   "|---|" + "---|" * len(gapped)]  # fmt: skip
        for algo in algos:
            got = {env: shares[(algo, env)] for env in gapped if (algo, env) in shares}
            if got:
                cells = [share_text(got[env], cell[(algo, env)]) if env in got else "—" for env in gapped]
                tables.append(f"| {algo} | " + " | ".join(cells) + " |")
    return tables


def suite_commits(runs: list[dict]) -> list[str]:
    return sorted({r["commit"] for r in runs})


# The headline suites first, then the rest alphabetically.
FIRST = ("safe_improvement", "safe_improvement_ablation", "mujoco", "reward_only")


def suites() -> list[Path]:
    # A suite still running has runs.jsonl but no results.md yet: it appears once it has its table.
    folders = sorted(p.parent for p in RESULTS.glob("*/runs.jsonl") if (p.parent / "results.md").is_file())
    return sorted(folders, key=lambda f: (FIRST.index(f.name) if f.name in FIRST else len(FIRST), f.name))


def page() -> str:
    lines = [
        "# Results",
        "",
        "Generated by `python benchmarks/results_page.py` from the committed benchmark outputs; every",
        "number links to the table, runs and command that produced it. Return: the interquartile mean",
        "(IQM) over seeds of the final deterministic return, with a 95 % percentile bootstrap interval;",
        "training cost: the IQM of `info[\"cost\"]` summed over every executed training step. SafeLSDPG's",
        "deterministic return is its `predict`'s: under the margin certificate the shielded system since commit",
        "40b3734 (its runs record the actor alone beside it, `actor_return`); its runs from before record the",
        "actor alone, unshielded.",
        "",
    ]
    for folder in suites():
        rel = folder.relative_to(ROOT)
        lines += [f"## Suite `{folder.name}`", "", *suite_table(folder), ""]
        lines += [f"Full table, informativeness check and plots: [{rel}/results.md](../{rel}/results.md).", ""]
        if (folder / "shield.md").is_file():
            lines += [f"What the shield did in each cost-aware run: [{rel}/shield.md](../{rel}/shield.md).", ""]
        if (folder / "notes.md").is_file():  # the analysis written beside the generated numbers
            lines += [(folder / "notes.md").read_text().strip(), ""]
        if (folder / "return_vs_cost.png").is_file():
            lines += [f"![return against training cost](../{rel}/return_vs_cost.png)", ""]
    lines += ["## Other measurements", ""]
    for name, what in OTHER_PAGES:
        if (RESULTS / name).is_file():
            lines.append(f"- [{name}](../benchmarks/results/{name}): {what}")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--print", dest="suites", nargs="+", default=None, help="print these suites' tables as one and stop"
    )
    args = parser.parse_args()
    if args.suites:
        print("\n".join(suite_table([RESULTS / name for name in args.suites])))
        return
    PAGE.parent.mkdir(exist_ok=True)
    PAGE.write_text(page())
    print(f"wrote {PAGE}")


if __name__ == "__main__":
    main()
