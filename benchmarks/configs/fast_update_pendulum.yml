# Issue 23: LSDPG's learning with the batched critics and fused Adam, against the reward-only suite's
# LSDPG rows (same configuration, earlier commit: benchmarks/results/reward_only/).
#   lipsafe-zoo benchmark --suite benchmarks/configs/fast_update_pendulum.yml -f logs -o benchmarks/results/fast_update/pendulum
name: fast-update-pendulum
seeds: 3
eval_episodes: 10
algos: [lsdpg]
envs:
  Pendulum-v1: 20000
hyperparams:
  lsdpg: {buffer_size: 200000}
