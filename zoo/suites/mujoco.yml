# Reward-only MuJoCo tasks: does LSDPG, which never executes a random action, learn as well as TD3
# without exploration noise (which executes none either)? LSDPG at its zoo entries (a product-budget
# Lipschitz actor, one L = 50 for every task since issue 54, before it 20 on HalfCheetah: both bounds on
# every task are the suite mujoco-lipschitz, and runs.jsonl keeps both);
# noise-free TD3 with LSDPG's 256-256 networks. TD3 as rl-baselines3-zoo runs it (uniform warm-up and
# Gaussian noise: random actions) is the suite mujoco-noisy.
#   lipsafe-zoo benchmark --suite mujoco -o benchmarks/results/mujoco   (resumable; --ray, or --shard K/N)
name: mujoco
seeds: 5
eval_episodes: 10
algos: [td3_nonoise, lsdpg]
# saturation_coef 0.0: LSDPG as these runs measured it, before the MuJoCo entry's pre-tanh penalty (issue 54).
hyperparams:
  td3_nonoise: {policy_kwargs: {net_arch: [256, 256]}}
  lsdpg: {saturation_coef: 0.0}
envs:
  HalfCheetah-v5: 30000
  Hopper-v5: 30000
  Walker2d-v5: 30000
