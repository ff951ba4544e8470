# The mujoco suite's tasks with stable-baselines3's TD3 as rl-baselines3-zoo configures it (uniform
# random actions until learning_starts, then Gaussian noise): the reference that pays in random actions.
#   lipsafe-zoo benchmark --suite mujoco-noisy -o benchmarks/results/mujoco_noisy
name: mujoco-noisy
seeds: 3
eval_episodes: 10
algos: [td3]
envs:
  HalfCheetah-v5: 30000
  Hopper-v5: 30000
  Walker2d-v5: 30000
