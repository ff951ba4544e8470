"""Fill a suite's cells with runs already measured under another label or suite, where the run is the same.

A run is determined by its environment, seed, budget and resolved settings; the benchmark's key also
holds the suite's label (``zoo.benchmark.Cell.key``), so a run measured as a variant (``lsdpg_l50``) is
not found once a zoo default changes to that variant's settings. This copies every source run whose
(environment, seed, budget, settings without ``variant_of``) equal a cell's into the suite's
``runs.jsonl`` under that cell's label and key, marked ``adopted_from`` (the source label), and skips
cells that already have a run. Nothing is re-run and no number changes.

Settings are compared as the algorithm receives them: a key that only restates its constructor's default
(``saturation_coef: 0.0``, ``exploration: actor``) or ``normalize: false`` is the same run as the key left
out, so a variant that spells out a default, once a zoo entry changes it, still finds its earlier runs; a
keyword that became a settings object's field (``margin_lipschitz: env`` → ``certificate: {margin: env}``,
``lipsafe.common.renamed``) is compared as the field, with the object's defaults left out. A SafeLSDPG run
under the margin certificate measured before ``predict`` deployed its shield is not adopted: its return was
the actor's alone.

    python benchmarks/adopt_runs.py --suite mujoco -o benchmarks/results/mujoco \\
        --from benchmarks/results/mujoco/runs.jsonl benchmarks/results/mujoco_walker2d/runs.jsonl
"""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import fields
from pathlib import Path

from lipsafe.common.lagrange import MultiplierSettings
from lipsafe.common.renamed import RENAMED
from lipsafe.lsdpg.settings import LipschitzSettings, NeighbourSettings, OptimisticExploration
from lipsafe.safe_lsdpg.settings import MarginCertificate, ShieldSettings
from zoo.benchmark import _cells, _check_cells, load_suite, read_runs
from zoo.config import constructor_defaults
from zoo.errors import ZooError
from zoo.registry import get_algo


@functools.cache  # one signature walk per algorithm, not per run
def _defaults(algo: str) -> dict:
    try:
        return constructor_defaults(get_algo(algo).cls)
    except ZooError:  # the controller, or a label that names no algorithm: nothing is a default
        return {}


def _identity(env: str, seed: int, n_timesteps: int | None, settings: dict, algo: str) -> str:
    """What determines a run: its task, seed, budget and the settings that differ from the algorithm's
    defaults (``algo``: the registered algorithm, a variant's ``variant_of``)."""
    defaults = _defaults(settings.get("variant_of", algo))
    settings = _grouped(settings, defaults)
    settings = {k: v for k, v in settings.items() if not (k in _REMOVED_AT and _same(_REMOVED_AT[k], v))}
    plain = {
        k: v for k, v in settings.items()
        if k != "variant_of" and not (k == "normalize" and v in (False, None))
        and not (k in defaults and _same(defaults[k], v))
    }  # fmt: skip
    return json.dumps([env, seed, n_timesteps, plain], sort_keys=True)


# Options removed after they measured no better (lipsafe.common.renamed.REMOVED), at the default they had: a
# run that spelled one out is the run without it.
_REMOVED_AT = {"anchor_coef": 0.0, "novelty_refresh": False, "optimistic_critic": True, "cost_virtual_weight": 0.0,
               "lipschitz_cost": "auto"}  # fmt: skip
_GROUPS = {
    "multiplier": MultiplierSettings, "certificate": MarginCertificate, "neighbours": NeighbourSettings,
    "lipschitz": LipschitzSettings, "exploration": OptimisticExploration, "shield": ShieldSettings,
}  # fmt: skip
# A group's shorthand as the mapping of fields it stands for (None: no such object, its fields inert).
_SHORTHAND = {("certificate", "env"): {}, ("exploration", "optimistic"): {}, ("exploration", "actor"): None,
              ("shield", True): {}}  # fmt: skip
# What a group left out stands for: its defaults ({}) or no object (None: the margin certificate is off, and
# exploration is the actor's).
_ABSENT = {"certificate": None, "exploration": None}


def _grouped(settings: dict, defaults: dict) -> dict:
    """Flat keywords of before moved into the settings object they became, for an algorithm that takes it
    (``defaults``: its constructor's), each object as the dict of its non-default fields (``certificate: env``
    is ``{margin: env}``: the defaults), and an object at its defaults as the keyword left out."""
    settings = dict(settings)
    groups = {group: settings.get(group, _ABSENT.get(group, {})) for group in _GROUPS if group in defaults}
    groups = {group: _SHORTHAND.get((group, value), value) if not isinstance(value, dict) else value
              for group, value in groups.items()}  # fmt: skip
    for old in [k for k in settings if k in RENAMED and RENAMED[k][0] in groups]:
        group, field_name = RENAMED[old]
        value = settings.pop(old)
        if group == "certificate" and field_name == "margin" and value is None:
            groups["certificate"] = None
        elif group == "certificate" and groups[group] is None:
            groups[group] = {field_name: value}
        elif isinstance(groups[group], dict):  # a field of an absent object (exploration: actor) is inert
            groups[group] = {**groups[group], field_name: value}
    for group, value in groups.items():
        if isinstance(value, dict):
            fields_ = {f.name: f.default for f in fields(_GROUPS[group])}
            value = {k: v for k, v in value.items() if not (k in fields_ and _same(fields_[k], v))}
            if not value and group not in _ABSENT:  # an object at its defaults: the keyword left out
                value = defaults[group]
        settings[group] = defaults[group] if value is None and group == "exploration" else value
    return settings


def _same(default: object, value: object) -> bool:
    return (type(default) is type(value) and default == value) or (
        isinstance(default, float) and isinstance(value, (int, float)) and not isinstance(value, bool)
        and float(value) == default
    )  # fmt: skip


def _deployed_unshielded(run: dict) -> bool:
    """A SafeLSDPG run under the margin certificate evaluated before ``predict`` deployed its shield (it records
    no ``actor_return``): its return is the actor's alone, not what the same run measures now."""
    settings = run["settings"]
    certified = settings.get("certificate") is not None or settings.get("margin_lipschitz") is not None
    return certified and "actor_return" not in run


def adopt(suite_name: str, folder: Path, sources: list[Path], dry_run: bool = False) -> list[dict]:
    suite = load_suite(suite_name)
    cells = _cells(suite)
    _check_cells(cells)
    target = folder / "runs.jsonl"
    have = {r["key"] for r in read_runs(target)} if target.exists() else set()
    measured: dict[str, dict] = {}
    for source in sources:
        for run in read_runs(source):
            if "failed" not in run and "settings" in run and not _deployed_unshielded(run):  # the newest wins
                measured[_identity(run["env"], run["seed"], run["n_timesteps"], run["settings"], run["algo"])] = run
    adopted = []
    for cell in cells:
        run = measured.get(_identity(cell.env_id, cell.seed, cell.n_timesteps, cell.settings, cell.spec_name))
        if cell.key in have or run is None:
            continue
        adopted.append({**run, "algo": cell.algo, "key": cell.key, "settings": cell.settings,
                        "adopted_from": run.get("adopted_from", run["algo"])})  # fmt: skip
        have.add(cell.key)
    if not dry_run:
        folder.mkdir(parents=True, exist_ok=True)
        with target.open("a") as fh:
            fh.writelines(json.dumps(row) + "\n" for row in adopted)
    return adopted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", required=True, help="a suite name (zoo/suites) or YAML path")
    parser.add_argument("-o", "--output", type=Path, required=True, help="the suite's results folder")
    parser.add_argument("--from", dest="sources", type=Path, nargs="+", required=True, help="runs.jsonl files")
    parser.add_argument("--dry-run", action="store_true")
    args = parser.parse_args()
    for row in adopt(args.suite, args.output, args.sources, args.dry_run):
        print(f"{row['algo']:14s} {row['env']:16s} seed {row['seed']}  <- {row['adopted_from']} ({row['commit']})")


if __name__ == "__main__":
    main()
