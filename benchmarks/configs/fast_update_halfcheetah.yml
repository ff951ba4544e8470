# Issue 23: LSDPG's learning with the batched critics and fused Adam, against the reward-only suite's
# LSDPG rows (same configuration, earlier commit: benchmarks/results/reward_only/).
#   lipsafe-zoo benchmark --suite benchmarks/configs/fast_update_halfcheetah.yml -f logs -o benchmarks/results/fast_update/halfcheetah
name: fast-update-halfcheetah
seeds: 3
eval_episodes: 10
algos: [lsdpg]
envs:
  HalfCheetah-v5: 30000
hyperparams:
  lsdpg: {buffer_size: 200000}
