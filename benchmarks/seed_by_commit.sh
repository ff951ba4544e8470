#!/usr/bin/env bash
# One LSDPG HalfCheetah-v5 run (30 000 steps, seed SEED, L = 20) of the code at COMMIT, through the
# archived benchmarks/learning.py of dec5d4c (the harness of benchmarks/results/archive/learning.md),
# with this checkout's installed dependencies. Writes OUT/lsdpg_HalfCheetah-v5_SEED.json.
#   bash benchmarks/seed_by_commit.sh COMMIT SEED OUT
set -euo pipefail
commit=$1 seed=$2 out=$(realpath -m "$3")
tree=$(mktemp -d)/lipsafe
git worktree add -f --detach "$tree" "$commit" >/dev/null
trap 'git worktree remove --force "$tree"' EXIT
mkdir -p "$out"
git show dec5d4c:benchmarks/learning.py | sed "s|^RESULTS = .*|RESULTS = Path(\"$out\")|" > "$tree/learning_harness.py"
(cd "$tree" && PYTHONPATH="$tree" python learning_harness.py run --algo lsdpg --env HalfCheetah-v5 --seed "$seed" \
    --lsdpg-kwargs '{"policy_kwargs": {"lipschitz_actor": 20}}')
