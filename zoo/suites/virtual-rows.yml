# Is the critic's interval term (the virtual rows: a neighbour's action evaluated in the sampled state, its
# value held inside Lipschitz bounds) doing anything? On HalfCheetah-v5 the interval never binds
# (train/virtual_active_fraction 0 at every logged update of the suites mujoco-saturation and
# mujoco-smoothing), on Walker2d-v5 on 0.7 % of the rows, on a short Pendulum-v1 run on 0-1.6 %. LSDPG with
# and without it (virtual_weight 0) on Pendulum-v1 at its zoo entry, 5 seeds.
#   lipsafe-zoo benchmark --suite virtual-rows -o benchmarks/results/virtual_rows   (resumable)
name: virtual-rows
seeds: 5
eval_episodes: 10
algos: [lsdpg, lsdpg_no_virtual]
variants:
  lsdpg_no_virtual:
    algo: lsdpg
    hyperparams: {virtual_weight: 0.0}
envs:
  Pendulum-v1: 20000
