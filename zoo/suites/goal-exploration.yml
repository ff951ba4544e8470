# Issue 33's goal tasks at its budget (FetchReach-v4: success >= 0.9 on every seed within 10 000 steps).
# lsdpg is the zoo entry (zoo/hyperparams/lsdpg.yml), which on FetchReach-v4 normalises the observations with
# VecNormalize (observations only; rl-zoo's FetchReach entries normalise) and on GoalPoint-v0 explores
# optimistically; lsdpg_raw is the entry without normalised observations (FetchReach's entry before this
# suite), lsdpg_optimistic the entry with optimistic exploration at its defaults (docs/design.md §5d) and
# lsdpg_actor the entry without it (GoalPoint's entry before this suite). TD3+HER with and without normalised
# observations, and without noise (td3_nonoise: its 100 warm-up steps are SB3's uniform random ones, which
# HER needs before it can sample). Zero random actions on every LSDPG
# run. FetchReach needs the `robotics` extra. Cells measured elsewhere with the same settings are adopted:
#   python benchmarks/adopt_runs.py --suite goal-exploration -o benchmarks/results/goal_exploration \
#       --from benchmarks/results/goal_exploration/runs.jsonl benchmarks/results/goal_conditioned/runs.jsonl
#   lipsafe-zoo benchmark --suite goal-exploration -f logs -o benchmarks/results/goal_exploration
name: goal-exploration
seeds: 3
eval_episodes: 20
eval_freq: 1000
algos: [lsdpg, lsdpg_raw, lsdpg_optimistic, lsdpg_actor, td3, td3_norm, td3_nonoise]
variants:
  lsdpg: {algo: lsdpg, seeds: 5}
  lsdpg_raw:
    algo: lsdpg
    hyperparams: {normalize: false}
  lsdpg_optimistic:
    algo: lsdpg
    seeds: 5
    hyperparams: {exploration: optimistic}
  lsdpg_actor:
    algo: lsdpg
    seeds: 5
    hyperparams: {exploration: actor}
  td3_norm:
    algo: td3
    hyperparams: {normalize: {norm_obs: true, norm_reward: false}}
envs:
  FetchReach-v4: 10000
  GoalPoint-v0: 3000
