# Issue 33: what the actor is pulled toward under the margin certificate (SafeLSDPG(shield={"pull": ...}),
# docs/design.md §5d). safe-improvement-margin's lsdpg_margin and lsdpg_margin_optimistic pull the actor toward
# every executed action it did not choose ("refused": the warm-up's and the controller's runs after a
# fallback included), which anchors it to the controller. "uncertified" asks
# the certificate at every update whether the actor's current action is certified at each sampled state, and
# pulls only where it is not: a trust region around the controller's measured runs. The cells of two
# options removed after this suite measured them ("unsafe", pulled only where the successor's margin was
# not proven; anchor_coef, a pull toward the fitted controller) are gone with them (docs/design.md).
#   lipsafe-zoo benchmark --suite safe-improvement-pull -f logs -o benchmarks/results/safe_improvement_pull
name: safe-improvement-pull
seeds: 3
eval_episodes: 20
algos: [lsdpg_margin_uncertified, lsdpg_margin_optimistic_uncertified, diagnostic_loose_recovery,
  diagnostic_loose_recovery_optimistic]
variants:
  lsdpg_margin_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}}
  lsdpg_margin_optimistic_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
  # Diagnostics, not safe learners: the way back's constant L_V cut from the documented 3.10 (with c_V 0.02) to
  # 0.01 (no slack), so that nearly every action whose one-step margin is proven counts as certified. They ask
  # whether the certified region is the only thing between the learner and the faster detour: if the learner
  # improved with the region out of its way, a certificate that grows the region faster would be the work.
  diagnostic_loose_recovery:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, recovery: 0.01}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}}
  diagnostic_loose_recovery_optimistic:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, recovery: 0.01}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
envs:
  HazardPointMass-v1: 15000
