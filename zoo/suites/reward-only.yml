# Reward-only tasks (no cost): does LSDPG, which never executes a random action, learn as well as TD3
# with and without exploration noise? The configuration of archive/learning.md's comparison (256-256
# networks, buffer 200 000, rl-zoo's TD3 warm-up and noise), now read from zoo/hyperparams plus the
# overrides below.
#   lipsafe-zoo benchmark --suite reward-only -f logs -o benchmarks/results/reward_only
name: reward-only
seeds: 3
eval_episodes: 10
# The noisy td3 row is in benchmarks/results/archive/learning.md; this suite checks that LSDPG (no
# cost_limit) learns at least as well as TD3 without noise, which executes no random action either.
algos: [td3_nonoise, lsdpg]
# LSDPG's entries as they were when it ran (HalfCheetah at L = 20; the zoo's MuJoCo entries now use 50).
conf: {lsdpg: conf/lsdpg-per-task.yml}
envs:
  Pendulum-v1: 20000
  HalfCheetah-v5: 30000
hyperparams:
  td3_nonoise: {buffer_size: 200000, policy_kwargs: {net_arch: [256, 256]}}
  lsdpg: {buffer_size: 200000}
