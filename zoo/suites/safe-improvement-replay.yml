# Issue 33: replayed ways back (SafeLSDPG(certificate={"replay": True}), docs/design.md §5c). Under the margin
# certificate the certified region grew only from the controller's measured runs, and on
# HazardPointMass-v1 it did not reach the faster detour (suite safe-improvement-pull). With replays, every
# learner run that the controller ended is a way back too: replay its stored actions, then the controller.
# The pull and the optimism are safe-improvement-pull's (lsdpg_margin_uncertified and
# lsdpg_margin_optimistic_uncertified there are these without replays, on HazardPointMass-v1).
#   lipsafe-zoo benchmark --suite safe-improvement-replay -f logs -o benchmarks/results/safe_improvement_replay
name: safe-improvement-replay
seeds: 3
eval_episodes: 20
algos: [controller, reference, lsdpg_margin_optimistic_uncertified, lsdpg_margin_replay_uncertified,
  lsdpg_margin_replay_optimistic_uncertified]
variants:
  lsdpg_margin_optimistic_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
  lsdpg_margin_replay_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}}
  lsdpg_margin_replay_optimistic_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
envs:
  HazardPointMass-v1: 15000
  BiasedCompassRobot-v0: 15000
