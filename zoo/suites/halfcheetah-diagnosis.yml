# One-seed probes of LSDPG's HalfCheetah-v5 gap in the reward-only suite: which part costs the return?
#   lipsafe-zoo benchmark --suite halfcheetah-diagnosis -o benchmarks/results/halfcheetah_diagnosis
name: halfcheetah-diagnosis
seeds: 1
eval_episodes: 10
algos: [lsdpg_noprox, lsdpg_noterms, lsdpg_as_td3]
# saturation_coef 0.0: LSDPG as these runs measured it, before the MuJoCo entry's pre-tanh penalty (issue 54).
variants:
  lsdpg_noprox:
    algo: lsdpg
    hyperparams: {buffer_size: 200000, proximal_coef: 0.0, saturation_coef: 0.0}
  lsdpg_noterms:
    algo: lsdpg
    hyperparams: {buffer_size: 200000, proximal_coef: 0.0, virtual_weight: 0.0, saturation_coef: 0.0}
  # Every term off and an unconstrained actor: LSDPG is then noise-free TD3 (a test checks the parameters).
  lsdpg_as_td3:
    algo: lsdpg
    hyperparams: {buffer_size: 200000, proximal_coef: 0.0, virtual_weight: 0.0, policy_kwargs: {net_arch: [256, 256], lipschitz_actor: null}, saturation_coef: 0.0}
envs:
  HalfCheetah-v5: 30000
