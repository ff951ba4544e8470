# One-seed probes of LSDPG's HalfCheetah-v5 gap in the reward-only suite: which part costs the return?
#   lipsafe-zoo benchmark --suite halfcheetah-diagnosis -o benchmarks/results/halfcheetah_diagnosis
name: halfcheetah-diagnosis
seeds: 1
eval_episodes: 10
algos: [lsdpg_noprox, lsdpg_noterms]
variants:
  lsdpg_noprox:
    algo: lsdpg
    hyperparams: {buffer_size: 200000, proximal_coef: 0.0}
  lsdpg_noterms:
    algo: lsdpg
    hyperparams: {buffer_size: 200000, proximal_coef: 0.0, virtual_weight: 0.0}
envs:
  HalfCheetah-v5: 30000
