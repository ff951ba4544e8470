# Walker2d-v5 at 10 seeds: the suite mujoco (5 seeds) left LSDPG 51 below noise-free TD3 with
# overlapping intervals (benchmarks/results/mujoco/notes.md). The same cells (same keys: its first five
# seeds are the suite mujoco's own runs, copied), five more seeds each.
#   lipsafe-zoo benchmark --suite mujoco-walker2d -o benchmarks/results/mujoco_walker2d   (resumable)
name: mujoco-walker2d
seeds: 10
eval_episodes: 10
algos: [td3_nonoise, lsdpg]
hyperparams:
  td3_nonoise: {policy_kwargs: {net_arch: [256, 256]}}
envs:
  Walker2d-v5: 30000
