# The actor's bound on MuJoCo: the product budget at L = 20 (the earlier zoo entry) against L = 50, the
# same 5 seeds of the suite mujoco, noise-free TD3 beside them. The zoo's entries take per task what this
# shows (zoo/hyperparams/lsdpg.yml). Its runs are the suites mujoco's and mujoco-walker2d's own, filled in
# by benchmarks/adopt_runs.py where a label changed (nothing is re-run for them):
#   lipsafe-zoo benchmark --suite mujoco-lipschitz -o benchmarks/results/mujoco_lipschitz   (resumable)
name: mujoco-lipschitz
seeds: 5
eval_episodes: 10
algos: [td3_nonoise, lsdpg_l20, lsdpg_l50]
# saturation_coef 0.0: LSDPG as these runs measured it, before the MuJoCo entry's pre-tanh penalty (issue 54).
variants:
  lsdpg_l20:
    algo: lsdpg
    hyperparams: {policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 20.0, lipschitz_budget: product}, saturation_coef: 0.0}
  lsdpg_l50:
    algo: lsdpg
    hyperparams: {policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 50.0, lipschitz_budget: product}, saturation_coef: 0.0}
hyperparams:
  td3_nonoise: {policy_kwargs: {net_arch: [256, 256]}}
envs:
  HalfCheetah-v5: 30000
  Hopper-v5: 30000
  Walker2d-v5: 30000
