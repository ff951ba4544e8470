# Issue 38: LSDPG with its gradient steps' products in bfloat16 (matmul_precision: medium) against the
# same learner in float32, HalfCheetah-v5 at the suite mujoco's configuration (the zoo's entry; the lsdpg
# rows are the suite mujoco's runs: same keys).
#   lipsafe-zoo benchmark --suite benchmarks/configs/precision_halfcheetah.yml -f logs -o benchmarks/results/precision/halfcheetah
name: precision-halfcheetah
seeds: 5
eval_episodes: 10
algos: [lsdpg, lsdpg_medium]
variants:
  lsdpg_medium: {algo: lsdpg, hyperparams: {matmul_precision: medium}}
envs:
  HalfCheetah-v5: 30000
