# LSDPG's MuJoCo entries as they were before issue 54 gave every task one actor bound: L per task, the
# higher return IQM of the suite mujoco-lipschitz at 30 000 steps (20 on HalfCheetah, 50 on Hopper and
# Walker2d), with Pendulum-v1's entry (zoo/hyperparams/lsdpg.yml) beside them. The suite reward-only reads
# its LSDPG cells from here (suite key conf), so that its committed HalfCheetah runs (L = 20) still count.
.base: &base
  policy: MlpPolicy
  learning_rate: 1.0e-3
  batch_size: 256
  buffer_size: 200000
  learning_starts: 0
  policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 20.0}

Pendulum-v1:
  <<: *base
  n_timesteps: 20000
  gamma: 0.98

.mujoco: &mujoco
  <<: *base
  n_timesteps: 1000000
  buffer_size: 1000000
  policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 20.0, lipschitz_budget: product}

HalfCheetah-v5: *mujoco
Hopper-v5: &mujoco_l50 {<<: *mujoco, policy_kwargs: {net_arch: [256, 256], lipschitz_actor: 50.0, lipschitz_budget: product}}
Walker2d-v5: *mujoco_l50
