"""Does the test suite notice a dropped term, weight or sign? Each mutation edits one line of the
library in a scratch copy of the repository, runs the tests that should catch it, and reports whether
they failed (caught) or passed (a hole in the tests).

    python benchmarks/mutations.py            # every mutation
    python benchmarks/mutations.py --only 3   # one of them

A mutation whose text is not found is reported as stale (the code moved on): update it here.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# (what it drops, file, original text, mutated text, tests that must catch it)
MUTATIONS = [
    ("the episode's cost so far in the shield's budget", "lipsafe/safe_lsdpg/safe_lsdpg.py",
     "remaining_budget(self.cost_limit, self.episode_costs.running)",
     "remaining_budget(self.cost_limit, 0 * self.episode_costs.running)", ["tests/test_shield.py"]),
    ("the multiplier in the Lagrangian actor loss", "lipsafe/common/losses.py",
     "(-q_values + multiplier * cost_values)", "(-q_values + cost_values)",
     ["tests/test_shield.py", "tests/test_td3lag.py"]),
    ("the shield's pull on refused rows", "lipsafe/safe_lsdpg/safe_lsdpg.py",
     "return loss + self.shield.coef * pull,", "return loss + 0 * pull,", ["tests/test_shield.py"]),
    ("the clip of the target smoothing noise", "lipsafe/common/losses.py",
     ".clamp(-noise_clip, noise_clip)", ".clamp(-noise_clip, 2 * noise_clip)",
     ["tests/test_lsdpg.py", "tests/test_shield.py", "tests/test_td3lag.py"]),
    ("TD3's min over the target critics", "lipsafe/common/losses.py",
     "gamma * th.min(th.cat(next_q, dim=1)", "gamma * th.max(th.cat(next_q, dim=1)",
     ["tests/test_lsdpg.py", "tests/test_td3lag.py"]),
    ("the cost side's max over the target critics", "lipsafe/common/losses.py",
     "return th.max(th.cat(cost_values, dim=1)", "return th.min(th.cat(cost_values, dim=1)",
     ["tests/test_shield.py", "tests/test_td3lag.py"]),
    ("the virtual critic loss's weight", "lipsafe/lsdpg/lsdpg.py",
     "return loss + self.virtual_weight * virtual_loss, info", "return loss + virtual_loss, info",
     ["tests/test_lsdpg.py"]),
    ("L_g in the margin bound", "lipsafe/safe_lsdpg/margin.py",
     "bound = neighbour_margins.unsqueeze(1) - margin_lipschitz * radius",
     "bound = neighbour_margins.unsqueeze(1) - radius", ["tests/test_margin.py"]),
    ("the action term of B_j", "lipsafe/safe_lsdpg/margin.py",
     "lipschitz_state * state_gaps.unsqueeze(1) + lipschitz_action * action_gaps",
     "lipschitz_state * state_gaps.unsqueeze(1) + 0 * action_gaps", ["tests/test_margin.py"]),
    ("the sign of the margin bound's Lipschitz term", "lipsafe/safe_lsdpg/margin.py",
     "bound = neighbour_margins.unsqueeze(1) - margin_lipschitz * radius",
     "bound = neighbour_margins.unsqueeze(1) + margin_lipschitz * radius", ["tests/test_margin.py"]),
    ("the way-back check (certificate)", "lipsafe/safe_lsdpg/margin.py",
     "return (self.margin >= 0) & self.way_back", "return self.margin >= 0", ["tests/test_margin.py"]),
    ("the rollout tube's growth", "lipsafe/safe_lsdpg/rollout.py",
     "scale, offset = alpha * scale, alpha * offset", "scale, offset = scale, offset", ["tests/test_rollout.py"]),
    ("the controller's slope in the rollout tube (L_a L_π)", "lipsafe/safe_lsdpg/rollout.py",
     "constants.state + constants.action * controller_lipschitz", "constants.state", ["tests/test_rollout.py"]),
    ("a rollout step's margin check", "lipsafe/safe_lsdpg/rollout.py",
     "proven = np.minimum(proven, (margins / constants.margin - offset) / scale)", "pass",
     ["tests/test_rollout.py"]),
    ("the rollout's terminal test (the distance to the measured state)", "lipsafe/safe_lsdpg/rollout.py",
     "reach = (values - constants.recovery_slack) / constants.recovery - gaps",
     "reach = (values - constants.recovery_slack) / constants.recovery", ["tests/test_rollout.py"]),
    ("the way-back check (shield)", "lipsafe/safe_lsdpg/shield.py",
     "ok = margin_ok & way_back & ~persisting[:, None]", "ok = margin_ok & ~persisting[:, None]",
     ["tests/test_margin.py"]),
    ("the sign of the recovery bound's Lipschitz term", "lipsafe/safe_lsdpg/margin.py",
     "bound = anchor_values.unsqueeze(1) - recovery_lipschitz * anchor_gaps",
     "bound = anchor_values.unsqueeze(1) + recovery_lipschitz * anchor_gaps", ["tests/test_margin.py"]),
    ("the least margin of a controller run (min → max)", "lipsafe/safe_lsdpg/margin.py",
     "np.minimum.accumulate", "np.maximum.accumulate", ["tests/test_margin.py"]),
    ("the controller's persistence after a fallback", "lipsafe/safe_lsdpg/certificate.py",
     "self.persisting |= decision.fallback", "pass", ["tests/test_margin.py"]),
    ("the optimistic bonus", "lipsafe/lsdpg/exploration.py",
     "return (q1 + q2) / 2 + optimism * ((q1 - q2).abs() / 2 + lipschitz_q * distance)", "return (q1 + q2) / 2",
     ["tests/test_exploration.py"]),
    ("the bonus's distance to what was executed", "lipsafe/lsdpg/exploration.py",
     "+ lipschitz_q * distance)", ")", ["tests/test_exploration.py"]),
    ("the ball's radius in the declared safe set's terminal test", "lipsafe/safe_lsdpg/rollout.py",
     "inside = np.asarray(safe_set(centres), dtype=np.float64).reshape(len(centres)) / lipschitz",
     "inside = np.where(np.asarray(safe_set(centres)).reshape(len(centres)) >= 0, np.inf, -np.inf)",
     ["tests/test_rollout.py"]),
    ("the critic's novelty bonus", "lipsafe/lsdpg/lsdpg.py",
     "rewards = rewards + exploration.novelty_bonus(", "rewards = rewards + 0 * exploration.novelty_bonus(",
     ["tests/test_exploration.py"]),
]  # fmt: skip


def run(index: int, mutation: tuple, scratch: Path) -> str:
    _, path, old, new, tests = mutation
    target = scratch / path
    text = target.read_text()
    if old not in text:
        return "stale"
    target.write_text(text.replace(old, new, 1))
    try:
        result = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-n", "0", "-p", "no:randomly", *tests],
            cwd=scratch, capture_output=True, text=True, env={"PYTHONPATH": str(scratch), "PATH": "/usr/bin:/bin"},
        )  # fmt: skip
    finally:
        target.write_text(text)
    return "caught" if result.returncode != 0 else "NOT CAUGHT"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", type=int, nargs="*", help="indices of the mutations to run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp) / "lipsafe"
        shutil.copytree(ROOT, scratch, ignore=shutil.ignore_patterns(".git", ".venv", "logs", "benchmarks/results"))
        for index, mutation in enumerate(MUTATIONS):
            if args.only and index not in args.only:
                continue
            print(f"{index:2d} {run(index, mutation, scratch):10s} {mutation[0]}", flush=True)


if __name__ == "__main__":
    main()
