"""What a benchmark suite file holds (:mod:`zoo.benchmark` reads, runs and aggregates it; :mod:`zoo.report`
writes its tables): a module of its own, so that neither of the two imports the other."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Suite:
    """What a suite file holds (the format: :mod:`zoo.benchmark`'s module docs)."""

    name: str
    algos: list[str]
    envs: dict[str, int | None]  # None: each algorithm's configured n_timesteps
    seeds: int = 3
    eval_episodes: int = 10
    hyperparams: dict[str, dict[str, Any]] = field(default_factory=dict)
    # label -> {"algo": registered name, "hyperparams": overrides}: several settings of one algorithm
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_freq: int = 0  # evaluate every N training steps (0: only after training)
    source: str = "command line"
    gym_packages: list[str] = field(default_factory=list)  # modules that register its environments
    conf: dict[str, str] = field(default_factory=dict)  # algorithm -> hyperparameter file (as train --conf)
    packages_folder: str = field(default_factory=os.getcwd)  # where they are imported from (Ray workers too)
    # the algorithm the probability of improvement compares every other with (None: statistics.DEFAULT_PEER)
    peer: str | None = None
