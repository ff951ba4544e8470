# Issue 38: LSDPG with its gradient steps' products in bfloat16 (matmul_precision: medium) against the
# same learner in float32, Pendulum-v1 at the reward-only configuration (the first three lsdpg seeds are
# benchmarks/results/fast_update/pendulum's runs: same keys).
#   lipsafe-zoo benchmark --suite benchmarks/configs/precision_pendulum.yml -f logs -o benchmarks/results/precision/pendulum
name: precision-pendulum
seeds: 5
eval_episodes: 10
algos: [lsdpg, lsdpg_medium]
variants:
  lsdpg_medium: {algo: lsdpg, hyperparams: {matmul_precision: medium}}
envs:
  Pendulum-v1: 20000
hyperparams:
  lsdpg: {buffer_size: 200000}
  lsdpg_medium: {buffer_size: 200000}
