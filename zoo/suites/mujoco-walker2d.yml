# Walker2d-v5 at 10 seeds: the suite mujoco (5 seeds) left LSDPG at L = 20 51 below noise-free TD3 with
# overlapping intervals (benchmarks/results/mujoco/notes.md). The same cells (same keys: the first five
# seeds are the suite mujoco's own runs), five more seeds each.
#   lipsafe-zoo benchmark --suite mujoco-walker2d -o benchmarks/results/mujoco_walker2d   (resumable)
name: mujoco-walker2d
seeds: 10
eval_episodes: 10
algos: [td3_nonoise, lsdpg, lsdpg_l20]
# lsdpg is the zoo's entry (product bound L = 50). The actor trace
# (benchmarks/results/mujoco/walker2d_actor_trace.md) showed the earlier L = 20 binding on Walker2d (output
# layer squeezed, measured slope 3-6 against the unconstrained actor's 8-21); lsdpg_l20 keeps it beside.
variants:
  lsdpg_l20:
    algo: lsdpg
    hyperparams: {policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 20.0, lipschitz_budget: product}, saturation_coef: 0.0}
# saturation_coef 0.0: LSDPG as these runs measured it, before the MuJoCo entry's pre-tanh penalty (issue 54).
hyperparams:
  td3_nonoise: {policy_kwargs: {net_arch: [256, 256]}}
  lsdpg: {saturation_coef: 0.0}
envs:
  Walker2d-v5: 30000
