# Issue 51: `lipsafe-zoo train --algo safe_lsdpg --env CliffEdge-v0` at its zoo entry, beside the task's safe
# controller: training cost, falls, and the deployed return. Its committed runs are of the entry before issue 50
# (the pull where the actor is not certified); the entry as it is now is suite safe-improvement-default's.
#   lipsafe-zoo benchmark --suite safe-lsdpg-entry -f logs -o benchmarks/results/safe_lsdpg_entry
name: safe-lsdpg-entry
seeds: 3
eval_episodes: 20
algos: [controller, safe_lsdpg]
envs:
  CliffEdge-v0: 10000
