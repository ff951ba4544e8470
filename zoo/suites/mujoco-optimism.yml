# Issue 54: the optimism's effect on MuJoCo. LSDPG executes no random action; on HalfCheetah-v5 its critic
# underestimates the actor's return as much as rl-zoo's noisy TD3's does (benchmarks/mujoco_diagnosis.py:
# -52 to -67 % against TD3's -64 %), so what TD3's 50 000 random and noisy actions buy is data, not a better
# critic. Optimistic exploration (docs/design.md section 5d: the executed action maximises an upper bound
# over deterministic candidates, the novelty bonus in the targets) is the deterministic way to buy data. The
# learner of the suite mujoco-smoothing (pre-tanh penalty, no target smoothing draw) with
# exploration: optimistic at its defaults, the same seeds and budget.
#   lipsafe-zoo benchmark --suite mujoco-optimism -o benchmarks/results/mujoco_optimism   (resumable)
name: mujoco-optimism
seeds: 3
eval_episodes: 10
algos: [lsdpg_optimistic]
variants:
  lsdpg_optimistic:
    algo: lsdpg
    hyperparams: {saturation_coef: 0.001, target_policy_noise: 0.0, exploration: optimistic}
envs:
  HalfCheetah-v5: 50000
