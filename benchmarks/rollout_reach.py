"""How far the margin certificate reaches with backup rollouts (issue 49): on one fixed buffer per task — the
controller's 1 000 warm-up steps plus 2 000 steps of the certified learner (SafeLSDPG, the task's documented
certificate, seed 0) — how many (state, action) pairs of a grid of actions at the learner's 2 000 states have
a proven margin, a measured way back (the one-step certificate) and a way back through a rollout of the
controller (``certificate.horizon``), with the tube grown by ``L_s + L_a L_π`` (open) or ``L_cl`` (closed), and
with the task's declared safe set as a terminal region too (``certificate.safe_set``, where a task documents one),
and with the controller's whole recoverable set computed from CliffEdge-v0's model (``cliff_edge.recoverable_set``).

    python benchmarks/rollout_reach.py > benchmarks/results/rollout_reach.md
"""

from __future__ import annotations

import dataclasses
import subprocess
import time
import warnings

import numpy as np
import torch as th

from lipsafe import MarginCertificate, SafeLSDPG
from lipsafe.envs import CONTROLLER_CONSTANTS, SAFE_CONTROLLERS
from lipsafe.envs.cliff_edge import recoverable_set

TASKS = ("CliffEdge-v0", "HazardPointMass-v1", "ConstrainedPendulum-v2", "BiasedCompassRobot-v1")
# {V₀ ≥ 0} of the documented controller computed by simulating the task's exact dynamics, with V₀'s documented
# slope L_V: not from data.
MODEL_SETS = {"CliffEdge-v0": (recoverable_set, CONTROLLER_CONSTANTS["CliffEdge-v0"]["recovery"])}
SETTINGS = [(1, "open"), (3, "open"), (1, "closed"), (3, "closed"), (5, "closed"), (10, "closed")]


def main() -> None:
    th.set_num_threads(1)
    warnings.simplefilter("ignore", UserWarning)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    print(f"# Backup rollouts: reach on a fixed buffer (commit {commit})\n")
    print("| task | certificate | pairs | margin proven | way back proven | certified | certify time (s) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for env_id in TASKS:
        model = SafeLSDPG("MlpPolicy", env_id, initial_policy=SAFE_CONTROLLERS[env_id], cost_limit=0.0, seed=0,
                          certificate="env", shield={"coef": 10.0}, learning_starts=1000, batch_size=256,
                          policy_kwargs={"net_arch": [64, 64], "lipschitz_actor": 20.0})  # fmt: skip
        model.learn(3000)
        buffer, shield = model.replay_buffer, model.certifier
        slots = np.arange(1000, 3000)
        obs = buffer.stored_observations(slots)
        dims = model.action_space.shape[0]
        grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 5)] * dims), -1).reshape(-1, dims)
        actions = np.repeat(grid[None], len(slots), axis=0)
        base = shield.settings
        rows = [("one-step", base)]
        if base.controller_lipschitz is not None:
            for horizon, tube in SETTINGS:
                closed = base.closed_loop_lipschitz if tube == "closed" else None
                if tube == "closed" and closed is None:
                    continue
                rows.append((f"rollout H={horizon} ({tube})",
                             dataclasses.replace(base, horizon=horizon, closed_loop_lipschitz=closed)))  # fmt: skip
        try:
            declared = MarginCertificate.for_env(env_id, safe_set="env")
        except ValueError:  # the task documents no safe set
            declared = None
        if declared is not None:
            with_set = dataclasses.replace(base, safe_set=declared.safe_set,
                                           safe_set_lipschitz=declared.safe_set_lipschitz)  # fmt: skip
            rows.append(("declared safe set, H=0", with_set))
            for horizon in (1, 3, 10):
                rows.append((f"declared safe set, rollout H={horizon} (closed)",
                             dataclasses.replace(with_set, horizon=horizon)))  # fmt: skip
        if env_id in MODEL_SETS:  # a set computed from the task's model: what a declared set can give at most
            model_set, lipschitz = MODEL_SETS[env_id]
            rows.append(("model's recoverable set, H=0", dataclasses.replace(
                base, safe_set=model_set, safe_set_lipschitz=lipschitz)))  # fmt: skip
        for label, settings in rows:
            shield.settings = settings
            start = time.perf_counter()
            cert, _ = shield._certify(buffer, buffer.stored_features(slots), obs, actions, shield.constants(), None,
                                      model._backup)  # fmt: skip
            elapsed = time.perf_counter() - start
            margin, way_back = cert.margin.numpy() >= 0, cert.way_back.numpy()
            print(f"| {env_id} | {label} | {margin.size} | {margin.sum()} | {way_back.sum()} | "
                  f"{(margin & way_back).sum()} | {elapsed:.2f} |")  # fmt: skip
        shield.settings = base
        if base.controller_lipschitz is None:
            print(f"| {env_id} | rollouts | — | — | — | — | no documented controller_lipschitz: none |")


if __name__ == "__main__":
    main()
