"""DPO on linear-quadratic tasks with a known optimal gain: the gain's path toward it, per transfer.

For each task of ``benchmarks/configs/dpo_linear.yml`` (``DoubleIntegrator-v0``: LQR; ``LQG1D-v0``: the
thesis code's scalar LQG), each value representation (``grid``, ``fitted``), start gain, transfer
(``displacement``, ``estimated``) and seed: DPO with the env's known reward, one line per run in
``paths.jsonl`` holding the gain, its distance to the optimal gain and the deterministic return
(``eval_episodes`` fixed starts) after every iteration; a task's ``sweeps`` vary one setting of the
fitted values at a time. ``report`` writes ``<task>.md`` (before → after per run), ``sweep.md`` and
``gain_paths_<task>.png``. Resumable; ``--shard K/N`` splits the runs between N processes.

    python benchmarks/dpo_linear.py run [--task double_integrator] [--shard 0/2]
    python benchmarks/dpo_linear.py report

Results: ``benchmarks/results/dpo_linear/``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th
from provenance import git_commit
from settings import load
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import lipsafe  # noqa: F401 - registers the environments
from lipsafe.dpo import DPO

OUT = Path(__file__).parent / "results" / "dpo_linear"
SETTINGS = load("dpo_linear")  # benchmarks/configs/dpo_linear.yml


def optimal_gain(task: dict) -> np.ndarray:
    """The optimal ``θ*`` of ``a = θ* s`` (``−K`` of the env's Riccati gain)."""
    return -gym.make(task["env"]).unwrapped.optimal_gain(task["optimal_gamma"]).reshape(-1)


def evaluate(model: DPO, task: dict) -> float:
    env = Monitor(gym.make(task["env"]))
    env.reset(seed=5)
    return float(evaluate_policy(model, env, n_eval_episodes=task["eval_episodes"])[0])


def representations(task: dict) -> dict[str, dict]:
    """Value representations and sweep points: label -> ``{"dpo": overrides, "seeds": n, "transfers": [...]}``."""
    labels = {
        label: {
            "dpo": spec["dpo"],
            "seeds": spec.get("seeds", task["seeds"]),
            "transfers": spec.get("transfers", list(task["transfers"])),
            "known_reward": spec.get("known_reward", True),
        }
        for label, spec in task.get("values", {"grid": {"dpo": {}}}).items()
    }
    for name, sweep in task.get("sweeps", {}).items():
        for setting in sweep["settings"]:
            labels[f"fitted {name}={setting}"] = {
                "dpo": {"values": "fitted", name: setting}, "seeds": sweep["seeds"], "transfers": [sweep["transfer"]]
            }  # fmt: skip
    return labels


def run_one(name: str, task: dict, start: str, transfer: str, values: str, seed: int) -> dict:
    env = gym.make(task["env"]).unwrapped
    optimum = optimal_gain(task)
    spec = representations(task)[values]
    overrides = {**task["dpo"], **task["transfers"][transfer], **spec["dpo"]}
    reward = env.reward if spec["known_reward"] else None  # None: the executed state's reward (L_R = 0)
    model = DPO(
        "LinearPolicy", task["env"], seed=seed, reward_function=reward, policy_kwargs=task["starts"][start],
        **overrides,
    )  # fmt: skip
    gains, returns = [model.policy.get_flat().tolist()], [evaluate(model, task)]
    began = time.perf_counter()
    failure = None
    while model.num_timesteps < task["steps"]:
        try:
            model.learn(task["iteration_steps"], reset_num_timesteps=False)
        except FloatingPointError as error:  # a diverged value iteration ends the run, recorded as such
            failure = f"step {model.num_timesteps}: {error}"
            break
        gains.append(model.policy.get_flat().tolist())
        returns.append(evaluate(model, task))
    distances = [float(np.linalg.norm(np.array(g) - optimum)) for g in gains]
    return {
        "task": name, "env": task["env"], "start": start, "transfer": transfer, "values": values, "seed": seed,
        "steps": model.num_timesteps, "optimal_gain": optimum.tolist(), "gains": gains, "distances": distances,
        "returns": returns, "random_actions": model.random_actions, "wall_s": time.perf_counter() - began,
        "failure": failure,
        "commit": git_commit(),
    }  # fmt: skip


def runs(path: Path) -> list[dict]:
    """Recorded runs; those from before the value representations were compared are the grid's."""
    lines = path.read_text().splitlines() if path.is_file() else []
    return [{"values": "grid", **json.loads(line)} for line in lines if line.strip()]


def run(task_names: list[str], shard: tuple[int, int]) -> None:
    th.set_num_threads(1)
    path = OUT / "paths.jsonl"
    done = {(r["task"], r["start"], r["transfer"], r["values"], r["seed"]) for r in runs(path)}
    cells = [
        (name, start, transfer, values, seed)
        for name in task_names
        for values, spec in representations(SETTINGS[name]).items()
        for start in SETTINGS[name]["starts"]
        for transfer in spec["transfers"]
        for seed in range(spec["seeds"])
    ]
    for number, cell in enumerate(cells):
        if number % shard[1] != shard[0] or cell in done:
            continue
        result = run_one(cell[0], SETTINGS[cell[0]], *cell[1:])
        print(f"{cell}: distance {result['distances'][0]:.3f} -> {result['distances'][-1]:.3f}, "
              f"return {result['returns'][0]:.2f} -> {result['returns'][-1]:.2f}", flush=True)  # fmt: skip
        with path.open("a") as f:
            f.write(json.dumps(result) + "\n")


def report() -> None:
    all_runs = runs(OUT / "paths.jsonl")
    sweep_lines = ["# Fitted values: one setting varied at a time (3 seeds, both starts)", ""]
    for name, task in SETTINGS.items():
        here = [r for r in all_runs if r["task"] == name]
        if not here:
            continue
        optimum = np.array(here[0]["optimal_gain"])
        labels = list(representations(task))
        main = [r for r in here if r["values"] in task.get("values", {"grid": {}})]
        commits = ", ".join(sorted({r["commit"] for r in main}))
        lines = [
            f"# DPO on {task['env']}: the gain against the optimal gain θ* = {np.round(optimum, 3).tolist()}",
            "",
            f"Commit(s) {commits}; one torch thread; {task['steps']} steps per run, one iteration every "
            f"{task['iteration_steps']} steps; the env's known reward; return: mean over {task['eval_episodes']} "
            f"deterministic episodes from fixed starts. DPO settings: `{task['dpo']}`; transfers: "
            f"`{task['transfers']}`; value representations: `{task.get('values')}` "
            "(`benchmarks/configs/dpo_linear.yml`). Every executed action is the deterministic policy's: "
            "random actions 0 in every run.",
            "Command: `python benchmarks/dpo_linear.py run && python benchmarks/dpo_linear.py report`",
            "",
            "| values | start | transfer | runs | distance halved | final gain within 10 % of θ* |",
            "|---|---|---|---|---|---|",
        ]
        groups: dict[tuple, list[dict]] = {}
        for r in sorted(main, key=lambda r: (labels.index(r["values"]), list(task["starts"]).index(r["start"]),
                                             r["transfer"], r["seed"])):  # fmt: skip
            groups.setdefault((r["values"], r["start"], r["transfer"]), []).append(r)
        for (values, start, transfer), group in groups.items():
            halved = sum(map(distance_halved, group))
            close = sum(r["distances"][-1] <= 0.1 * np.linalg.norm(optimum) for r in group)
            lines.append(f"| {values} | {start} | {transfer} | {len(group)} | {halved} | {close} |")
        lines += [
            "",
            "| values | start | transfer | seed | ‖θ − θ*‖ before → after | after / ‖θ*‖ | best on the path "
            "| return before → after | θ after | halved? | wall (s) |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines += [row(r, optimum) for group in groups.values() for r in group]
        (OUT / f"{name}.md").write_text("\n".join(lines) + "\n")
        plot(name, task, main, optimum)
        sweeps = [r for r in here if r["values"].startswith("fitted ") and r["values"] in labels]
        if sweeps:
            sweep_lines += [
                f"## {task['env']} (command and settings as in [{name}.md]({name}.md))",
                "",
                "| setting | transfer | start | final ‖θ − θ*‖ per seed | halved |",
                "|---|---|---|---|---|",
            ]
            for label in labels:
                for start in task["starts"]:
                    group = sorted((r for r in sweeps if r["values"] == label and r["start"] == start),
                                   key=lambda r: r["seed"])  # fmt: skip
                    if group:
                        finals = ", ".join(
                            f"{r['distances'][-1]:.3f}" + (" (diverged)" if r.get("failure") else "") for r in group
                        )
                        halved = sum(map(distance_halved, group))
                        sweep_lines.append(
                            f"| {label.removeprefix('fitted ')} | {group[0]['transfer']} | {start} | {finals} "
                            f"| {halved}/{len(group)} |"
                        )
            sweep_lines.append("")
    if len(sweep_lines) > 2:
        (OUT / "sweep.md").write_text("\n".join(sweep_lines))


def distance_halved(r: dict) -> bool:
    """The issue's bar: the final gain at most half as far from θ* as the start gain."""
    return r["distances"][-1] <= r["distances"][0] / 2


def row(r: dict, optimum: np.ndarray) -> str:
    d = r["distances"]
    halved = ("yes" if distance_halved(r) else "no") + (
        f" (diverged, {r['failure'].split(':')[0]})" if r.get("failure") else ""
    )
    return (
        f"| {r['values']} | {r['start']} | {r['transfer']} | {r['seed']} | {d[0]:.3f} → {d[-1]:.3f} | "
        f"{d[-1] / np.linalg.norm(optimum):.1%} | {min(d):.3f} | {r['returns'][0]:.2f} → {r['returns'][-1]:.2f} | "
        f"{np.round(r['gains'][-1], 3).tolist()} | {halved} | {r['wall_s']:.0f} |"
    )


def plot(name: str, task: dict, here: list[dict], optimum: np.ndarray) -> None:
    """One panel of gain paths per value representation, and every run's distance to θ*."""
    transfers, values = list(task["transfers"]), list(task.get("values", {"grid": {}}))
    fig, axes = plt.subplots(1, len(values) + 1, figsize=(5.2 * (len(values) + 1), 4.2), squeeze=False)
    axes = axes[0]
    labelled = set()
    for r in here:
        colour = f"C{transfers.index(r['transfer'])}"
        panel = values.index(r["values"])
        style = [":", "-.", "-", "--"][panel % 4]  # the last panel: one line style per representation
        gains = np.array(r["gains"])
        label = f"{r['values']}, {r['transfer']}" if (r["values"], r["transfer"]) not in labelled else None
        labelled.add((r["values"], r["transfer"]))
        if gains.shape[1] >= 2:
            axes[panel].plot(gains[:, 0], gains[:, 1], "-", color=colour, alpha=0.7, label=label)
            axes[panel].plot(gains[0, 0], gains[0, 1], "o", color="k", ms=4)
        else:
            axes[panel].plot(np.arange(len(gains)) * task["iteration_steps"], gains[:, 0], color=colour, alpha=0.7,
                             label=label)  # fmt: skip
        steps = np.arange(len(r["distances"])) * task["iteration_steps"]
        axes[-1].plot(steps, r["distances"], style, color=colour, alpha=0.7, label=label)
    for panel, label in enumerate(values):
        ax = axes[panel]
        ax.set_title(f"values: {label}")
        if len(optimum) >= 2:
            ax.plot(*optimum[:2], "*", color="red", ms=14, label="LQR gain")
            ax.set_xlabel("θ₁ (position gain)")
            ax.set_ylabel("θ₂ (velocity gain)")
        else:
            ax.axhline(optimum[0], color="red", ls="--", label="optimal gain")
            ax.set_xlabel("training steps")
            ax.set_ylabel("θ")
    axes[-1].set_xlabel("training steps")
    axes[-1].set_ylabel("‖θ − θ*‖")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"DPO on {task['env']}: every seed and start gain, one colour per transfer")
    fig.tight_layout()
    fig.savefig(OUT / f"gain_paths_{name}.png", dpi=90)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["run", "report"])
    parser.add_argument("--task", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--shard", default="0/1", help="K/N: this process runs the cells numbered K modulo N")
    args = parser.parse_args()
    k, n = (int(x) for x in args.shard.split("/"))
    if args.command == "run":
        run(args.task, (k, n))
    else:
        report()


if __name__ == "__main__":
    main()
