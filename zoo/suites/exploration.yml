# Exploration without a random action (issue 33): MountainCarContinuous-v0, whose reward is reached only
# after a sustained swing. TD3 with rl-zoo's Ornstein-Uhlenbeck noise (sigma 0.5), LSDPG at its zoo
# entry, and LSDPG with optimistic exploration (docs/design.md §5d): the
# maximiser of an optimistic bound over deterministic candidates, and a novelty bonus in the critic's
# targets. 50 000 steps (rl-zoo trains TD3 for 300 000), 64-64 networks for all three (what fits here).
# The zoo's entry is lsdpg_optimistic_norm_sat's configuration since issue 33 (lsdpg's cells are those runs,
# adopted); lsdpg_intervals is the entry before it, and the other variants spell out the defaults the entry
# changed (saturation_coef: 0.0, normalize: false), so that they stay the runs they were. The novelty_refresh
# cells were removed with their option (docs/design.md):
#   python benchmarks/adopt_runs.py --suite exploration -o benchmarks/results/exploration \
#       --from benchmarks/results/exploration/runs.jsonl
#   lipsafe-zoo benchmark --suite exploration -f logs -o benchmarks/results/exploration
name: exploration
seeds: 5
eval_episodes: 10
algos: [td3, td3_nonoise, lsdpg, lsdpg_intervals, lsdpg_optimistic, lsdpg_optimistic_half, lsdpg_optimistic_norm,
  lsdpg_optimistic_norm_sat, lsdpg_optimistic_sat, lsdpg_optimistic_norm_sat10]
hyperparams:
  td3: {policy_kwargs: {net_arch: [64, 64]}}
  td3_nonoise: {policy_kwargs: {net_arch: [64, 64]}}  # TD3 without noise or random warm-up
  lsdpg: {policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}}
variants:
  # The zoo's entry before issue 33: optimistic intervals, the deterministic actor executed.
  lsdpg_intervals:
    algo: lsdpg
    hyperparams:
      neighbours: {interval_mode: optimistic}
      exploration: actor
      saturation_coef: 0.0
      normalize: false
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  lsdpg_optimistic:
    algo: lsdpg
    hyperparams:
      exploration: {optimism: 2.0}
      saturation_coef: 0.0
      normalize: false
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  # The same, with the optimism gone half-way, so that the critic ends on the task's own reward.
  lsdpg_optimistic_half:
    algo: lsdpg
    hyperparams:
      exploration: {optimism: 2.0, decay: 0.5}
      saturation_coef: 0.0
      normalize: false
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  # The same, with observations normalised (VecNormalize, observations only): the novelty is a distance
  # between states, and MountainCar's velocity spans 0.14 against the position's 1.8, so without it a new
  # velocity (the energy a swing builds) is invisible to the bonus.
  lsdpg_optimistic_norm:
    algo: lsdpg
    hyperparams:
      exploration: {optimism: 2.0}
      saturation_coef: 0.0
      normalize: {norm_obs: true, norm_reward: false}
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  # Normalised, with the actor's pre-tanh penalty (saturation_coef, SAC's original 1e-3): the failed
  # lsdpg_optimistic_norm seeds ended with a tanh input of 10-37 everywhere (full force, no gradient).
  lsdpg_optimistic_norm_sat:
    algo: lsdpg
    seeds: 15  # seeds 5-9 run after the coefficient was chosen on 0-4, 10-14 after it became the zoo entry
    hyperparams:
      exploration: {optimism: 2.0}
      saturation_coef: 0.001
      normalize: {norm_obs: true, norm_reward: false}
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  # Its ablation: the penalty without normalised observations, and ten times the penalty.
  lsdpg_optimistic_sat:
    algo: lsdpg
    hyperparams:
      exploration: {optimism: 2.0}
      normalize: false
      saturation_coef: 0.001
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  lsdpg_optimistic_norm_sat10:
    algo: lsdpg
    seeds: 10
    hyperparams:
      exploration: {optimism: 2.0}
      saturation_coef: 0.01
      normalize: {norm_obs: true, norm_reward: false}
      policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
envs:
  MountainCarContinuous-v0: 50000
