"""Benchmark cells as Ray tasks: one machine's cores or a cluster, with this process the only writer.

``lipsafe-zoo benchmark --suite NAME --ray`` starts an embedded local Ray with this machine's cores;
``--ray ADDRESS`` (``auto``, ``ray://head:10001``) joins a running cluster (``ray start --head`` on one
machine, ``ray start --address HEAD:6379`` on the others). Every (variant, task, seed) cell is one task
asking for one CPU. Results come back to the head process, which alone appends to ``runs.jsonl``, as each
cell finishes: the file stays the resumable record it is, and the same command resumes an interrupted
campaign without re-running a finished cell.

A worker lost mid-cell (a killed process, a lost node) is a system failure: Ray runs the task again
(``max_retries``), from nothing, and the cell is recorded once. A cell that raises for its own reasons is
not retried: it is recorded as failed with its one-line error, and the campaign goes on (delete its line
from ``runs.jsonl`` to run it again). A cell's result does not depend on where it ran: each run is seeded
by its cell and uses one torch thread, as the serial run does.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

from tqdm import tqdm

from zoo.errors import ZooError

MAX_RETRIES = 3  # re-runs of a cell whose worker died (system failures only)


def _ray():
    try:
        import ray
    except ImportError:
        raise ZooError("--ray needs Ray: pip install -e '.[ray]'") from None
    return ray


def _cell_task(
    run_cell: Callable[..., tuple[dict[str, Any], str | None]], cell: Any, config: Any, suite: Any, options: Any
) -> tuple[dict[str, Any], str | None]:
    """A cell in a Ray worker: one torch thread, lipsafe's environments registered, as in the serial run.
    ``run_cell`` is the benchmark's (passed by reference: this module imports nothing of the benchmark's)."""
    import torch as th

    import lipsafe  # noqa: F401 - registers the environments
    from zoo.packages import import_gym_packages

    th.set_num_threads(1)
    import_gym_packages(getattr(suite, "gym_packages", []), getattr(suite, "packages_folder", None))
    return run_cell(cell, config, suite, options)


def one_line(error: BaseException) -> str:
    """The cause of a failed task in one line (Ray wraps it in a traceback)."""
    cause = getattr(error, "cause", None) or error
    return f"{type(cause).__name__}: {' '.join(str(cause).split())}"[:500]


def run_on_ray(
    todo: list[tuple[int, Any]],
    configs: dict[tuple[str, str], Any],
    suite: Any,
    options: Any,
    record: Callable[[Any, dict[str, Any]], None],
    run_cell: Callable[..., tuple[dict[str, Any], str | None]],
    address: str | None,
    progress: bool,
    log: Callable[..., Any] = print,
) -> None:
    """Run ``todo``'s cells as Ray tasks (each ``run_cell(cell, config, suite, options)``, the benchmark's) and
    ``record`` each result (or failure) as it arrives."""
    ray = _ray()
    started_here = not ray.is_initialized()
    scratch = None  # the embedded Ray's own session folder: removed after a campaign without failures
    failures = 0
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is None:
            kwargs["num_cpus"] = os.cpu_count()
            # Ray starts its workers at nice 15, as background work: here the cells are the work, and at
            # nice 15 anything else on the machine starves them (a 4-cell test took 20 minutes beside two
            # training processes, against 15 s serially).
            os.environ.setdefault("RAY_worker_niceness", "0")
            # Ray keeps every session's logs under /tmp/ray for good; ours go to a folder of their own.
            scratch = tempfile.mkdtemp(prefix=f"lipsafe-ray-{os.getpid()}-", dir="/tmp")  # short socket paths
            kwargs["_temp_dir"] = scratch
        ray.init(address=address, **kwargs)
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_cell_task)
    pending = {}
    for _, cell in todo:
        config = configs[(cell.algo, cell.env_id)]
        pending[task.remote(run_cell, cell, config, suite, options)] = cell
    cpus = int(ray.cluster_resources().get("CPU", 1))
    log(f"{len(pending)} cell(s) on Ray ({cpus} CPUs)", flush=True)
    bar = tqdm(total=len(pending), unit="run", file=sys.stderr, disable=not progress, desc=suite.name)
    started, serial, finished = time.monotonic(), 0.0, 0
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            cell = pending.pop(ready[0])
            try:
                result, warning = ray.get(ready[0])
            except ray.exceptions.RayTaskError as error:  # the cell's own failure: recorded, not retried
                failures += 1
                record(cell, {"failed": one_line(error)})
                log(f"failed: {cell.algo} on {cell.env_id}, seed {cell.seed}: {one_line(error)}", flush=True)
            else:
                if warning:
                    print(warning, file=sys.stderr)
                record(cell, result)
                serial += float(result.get("wall_time_s", 0.0))
                finished += 1
                log(f"done: {cell.algo} on {cell.env_id}, seed {cell.seed}", flush=True)
            bar.update()
            bar.set_postfix_str(f"running {min(len(pending), cpus)}, left {len(pending)}")
    finally:
        bar.close()
        elapsed = time.monotonic() - started
        if finished:  # each cell's own wall time, summed, is what the serial run would have taken
            log(f"{finished} cell(s) in {elapsed:.0f} s on Ray; their own wall times sum to {serial:.0f} s "
                f"(the serial run): {serial / max(elapsed, 1e-9):.2f}x", flush=True)  # fmt: skip
        for ref in pending:  # Ctrl-C: the unfinished cells are not recorded; the same command resumes
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()
        if scratch is not None:
            if failures or pending:
                log(f"Ray's logs of this campaign: {scratch}", flush=True)
            else:
                shutil.rmtree(scratch, ignore_errors=True)
