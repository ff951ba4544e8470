# benchmarks/dpo_linear.py: DPO's two transfers on linear-quadratic tasks with a known optimal gain.
# displacement: the observed displacement shifted to the evaluating state, with the honest per-coordinate
#   L_Δs = |A − I| on the double integrator (0 on LQG1D, where A = 1 makes it exact);
# estimated: a ridge least-squares model of the displacement (degree 1: the model class contains the
#   dynamics, so L_Δs = 0 and the box is the residual bound).
# values: the value representations compared (DPO overrides, and each one's seed count). grid: the
#   thesis's fixed grid (its runs are the 3 seeds of commits 852a6c4..ed60bd7, before the estimated
#   transfer's leverage check); grid_leverage: the grid's estimated transfer re-run with that check
#   (DPO's default leverage_factor); fitted: a quadratic value fitted on the visited states (issue 39);
#   fitted_unknown_reward: the same without the env's known reward (known_reward: false; lipschitz_reward 0);
#   fitted_lipschitz_reward: without it, with L_R = 6 (the reward's slope 2‖s‖ over the start box |s| ≤ 2).
# sweeps: one setting of the fitted values varied at a time, on every start and 3 seeds (sweep.md).
double_integrator:
  env: DoubleIntegrator-v0
  steps: 6000
  iteration_steps: 250          # one DPO iteration: 5 episodes of 50 steps
  seeds: 5
  optimal_gamma: 0.99           # the discount of the LQR gain the distance is measured to
  eval_episodes: 30
  starts:
    "K=[0.2, 0.8]": {initial_gain: [[-0.2, -0.8]], bias: false}
    "K=[0.6, 1.8]": {initial_gain: [[-0.6, -1.8]], bias: false}
  dpo: {n_episodes: 5, bins: 10, clip_low: [-5, -5], clip_high: [5, 5], gamma: 0.99}
  transfers:
    displacement: {transfer: displacement, lipschitz_delta: [[0, 1], [0, 0]]}
    estimated: {transfer: estimated, lipschitz_delta: 0.0}
  values:
    grid: {seeds: 3, dpo: {values: grid}}
    grid_leverage: {seeds: 3, transfers: [estimated], dpo: {values: grid}}
    fitted: {dpo: {values: fitted}}
    fitted_unknown_reward: {seeds: 3, transfers: [displacement], known_reward: false, dpo: {values: fitted}}
    fitted_lipschitz_reward:
      {seeds: 3, transfers: [displacement], known_reward: false, dpo: {values: fitted, lipschitz_reward: 6.0}}
  sweeps:
    n_candidates: {transfer: displacement, seeds: 3, settings: [16, 32, 64, 128, 256]}
    leverage_factor: {transfer: estimated, seeds: 3, settings: [1, 3, 10, 30, 100, .inf]}
lqg1d:
  env: LQG1D-v0
  steps: 4000
  iteration_steps: 100          # 5 episodes of 20 steps
  seeds: 5
  optimal_gamma: 0.9
  eval_episodes: 30
  starts:
    "θ=-0.9": {initial_gain: [[-0.9]], bias: false}
    "θ=-0.2": {initial_gain: [[-0.2]], bias: false}
  dpo: {n_episodes: 5, bins: 10, gamma: 0.9}
  transfers:
    displacement: {transfer: displacement, lipschitz_delta: 0.0}
    estimated: {transfer: estimated, lipschitz_delta: 0.0}
  values:
    grid: {seeds: 3, dpo: {values: grid}}
    grid_leverage: {seeds: 3, transfers: [estimated], dpo: {values: grid}}
    fitted: {dpo: {values: fitted}}
