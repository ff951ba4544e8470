"""What the cost-aware LSDPG's shield did in each run of a suite, read from the runs' tensorboard logs.

For every run of a cost-aware LSDPG (a run that logged ``safety/shield_fraction``): the fraction of
steps where the shield replaced the candidate, the fraction whose executed action was certified, the
false certifications (certified steps that incurred cost) against all costly steps, the final λ and
the cost critic's Lipschitz estimate, and the refused fraction over the last fifth of training (from the
cumulative fraction logged at two steps). Writes ``shield.md`` into the suite's results folder.

    python benchmarks/shield_stats.py benchmarks/results/safe_improvement
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

KEYS = {
    "safety/shield_fraction": "shield fraction",
    "safety/certified_fraction": "certified fraction",
    "safety/false_certifications": "false certifications",
    "train/lagrange_multiplier": "λ",
    "lipschitz/cost_critic": "L_Qc estimate",
}


def _accumulator(run_dir: Path) -> EventAccumulator | None:
    """The run's last tensorboard log, if it logged the shield."""
    events = sorted(run_dir.glob("*/events.out.tfevents.*"))
    if not events:
        return None
    accumulator = EventAccumulator(str(events[-1]))
    accumulator.Reload()
    return accumulator if "safety/shield_fraction" in accumulator.Tags()["scalars"] else None


def refused_at_end(accumulator: EventAccumulator, learning_starts: int, share: float = 0.2) -> float | None:
    """The shield's refused fraction over the last ``share`` of the shielded steps: the logged cumulative
    fraction ``f(t)`` over ``t − learning_starts`` shielded steps, differenced between two logs."""
    series = [(e.step - learning_starts, e.value) for e in accumulator.Scalars("safety/shield_fraction")]
    series = [(steps, value) for steps, value in series if steps > 0]
    if len(series) < 2:
        return None
    last_steps, last = series[-1]
    earlier = [(steps, value) for steps, value in series if steps <= (1 - share) * last_steps] or series[:1]
    steps, value = earlier[-1]
    return (last * last_steps - value * steps) / (last_steps - steps)


def last_values(accumulator: EventAccumulator) -> dict[str, float]:
    tags = set(accumulator.Tags()["scalars"])
    return {key: accumulator.Scalars(key)[-1].value for key in KEYS if key in tags}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a suite's results folder (holding runs.jsonl)")
    args = parser.parse_args()
    lines = [
        "# The shield in each cost-aware run",
        "",
        f"Read from the runs' tensorboard logs by `python benchmarks/shield_stats.py {args.folder}`. False",
        "certifications: executed steps the shield had certified that incurred cost, beside the run's whole",
        "training cost; their rate is over the certified steps.",
        "",
        "| env | algo | seed | training cost | false certifications | rate | shield fraction | refused, last "
        "fifth | certified fraction | λ | L_Qc |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for line in (args.folder / "runs.jsonl").read_text().splitlines():
        run = json.loads(line)
        accumulator = _accumulator(Path(run["run_dir"]))
        if accumulator is None:
            continue
        values = last_values(accumulator)
        shielded_steps = run["n_timesteps"] - run["settings"].get("learning_starts", 0)  # after the warm-up
        certified_steps = values["safety/certified_fraction"] * shielded_steps
        false = values["safety/false_certifications"]
        end = refused_at_end(accumulator, run["settings"].get("learning_starts", 0))
        lines.append(
            f"| {run['env']} | {run['algo']} | {run['seed']} | {run['cumulative_cost']:.0f} | {false:.0f} | "
            f"{false / max(certified_steps, 1):.2%} | {values['safety/shield_fraction']:.3f} | "
            f"{'—' if end is None else f'{end:.3f}'} | "
            f"{values['safety/certified_fraction']:.3f} | {values['train/lagrange_multiplier']:.3g} | "
            f"{values['lipschitz/cost_critic']:.3g} |"
        )
    (args.folder / "shield.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
