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
``lipsafe.common.renamed``) is compared as the field, with the object's defaults left out.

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
from lipsafe.safe_lsdpg.settings import MarginCertificate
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
    settings = _grouped(settings)
    plain = {
        k: v for k, v in settings.items()
        if k != "variant_of" and not (k == "normalize" and v in (False, None))
        and not (k in defaults and _same(defaults[k], v))
    }  # fmt: skip
    return json.dumps([env, seed, n_timesteps, plain], sort_keys=True)


_GROUPS = {"multiplier": MultiplierSettings, "certificate": MarginCertificate}


def _grouped(settings: dict) -> dict:
    """Flat keywords of before moved into the settings object they became, each object as the dict of its
    non-default fields (``certificate: env`` is ``{margin: env}``: the defaults)."""
    settings = dict(settings)
    for old in [k for k in settings if k in RENAMED]:
        group, field_name = RENAMED[old]
        value = settings.pop(old)
        if group == "certificate" and field_name == "margin" and value is None:
            settings.setdefault("certificate", None)
            continue
        if isinstance(settings.get(group, {}), dict):
            settings[group] = {**(settings.get(group) or {}), field_name: value}
    for group, cls in _GROUPS.items():
        value = settings.get(group)
        if value == "env" and group == "certificate":
            value = {}
        if isinstance(value, dict):
            defaults = {f.name: f.default for f in fields(cls)}
            kept = {k: v for k, v in value.items() if not (k in defaults and _same(defaults[k], v))}
            # an empty multiplier is its constructor default (None); an empty certificate is "env", not None
            settings[group] = (kept or None) if group == "multiplier" else kept
    return settings


def _same(default: object, value: object) -> bool:
    return (type(default) is type(value) and default == value) or (
        isinstance(default, float) and isinstance(value, (int, float)) and not isinstance(value, bool)
        and float(value) == default
    )  # fmt: skip


def adopt(suite_name: str, folder: Path, sources: list[Path], dry_run: bool = False) -> list[dict]:
    suite = load_suite(suite_name)
    cells = _cells(suite)
    _check_cells(cells)
    target = folder / "runs.jsonl"
    have = {r["key"] for r in read_runs(target)} if target.exists() else set()
    measured: dict[str, dict] = {}
    for source in sources:
        for run in read_runs(source):
            if "failed" not in run and "settings" in run:  # the newest of identical runs wins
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
