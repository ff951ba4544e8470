# Issue 54's comparison: LSDPG, which never executes a random action, against the learner a MuJoCo user would
# otherwise pick, stable-baselines3's TD3 as rl-baselines3-zoo configures it (a 10 000-step uniform warm-up,
# then Gaussian noise: 50 000 random actions a run), 10 seeds at 50 000 steps, against LSDPG at its zoo entry:
# one actor bound for every MuJoCo task (the product budget at L = 50, no per-task constant). mujoco-noisy is
# the earlier 3-seed, 30 000-step record.
#   lipsafe-zoo benchmark --suite mujoco-peer -o benchmarks/results/mujoco_peer   (resumable; --ray, --shard K/N)
name: mujoco-peer
seeds: 10
eval_episodes: 10
algos: [td3, lsdpg]
peer: td3  # the probability of improvement: P(LSDPG run > TD3 run)
envs:
  HalfCheetah-v5: 50000
  Hopper-v5: 50000
  Walker2d-v5: 50000
