# Issue 50's ablation: the critics' objective × how the shield explores, under the margin certificate with each
# task's documented constants (safe_lsdpg's zoo entry otherwise).
#   objective — executed: the critics on what the shielded system executes, no pull (shield: {target: executed,
#     coef: 0}); pulls: TD3's targets and the pull toward the executed action where the actor's current action
#     is not certified (target: actor, coef: 10, pull: uncertified); both: the two together; proposed: the
#     executed objective with the critics' action the actor's proposal wherever it was asked (target: proposed).
#   exploration — none: the shield's candidates are the halvings 1, 1/2, 1/4, 1/8 of the way from the
#     controller's action to the actor's (steps: null); frontier: the fractions k/16 (steps: 16), so the
#     largest certified one lies at the certified set's frontier along that segment, to 1/16; optimistic: the
#     optimistic candidates best first (exploration: {optimism: 0.5}), then the halvings.
#   lipsafe-zoo benchmark --suite safe-improvement-frontier -f logs -o benchmarks/results/safe_improvement_frontier
name: safe-improvement-frontier
seeds: 3
eval_episodes: 20
algos: [controller, reference, executed_none, executed_frontier, executed_optimistic, pulls_none, pulls_frontier,
  pulls_optimistic, both_none, both_frontier, both_optimistic, proposed_none, proposed_frontier]
variants:
  executed_none:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 0.0, steps: null}}
  executed_frontier:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 0.0, steps: 16}}
  executed_optimistic:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 0.0, steps: null}, exploration: {optimism: 0.5}}
  pulls_none:
    algo: safe_lsdpg
    hyperparams: {shield: {target: actor, coef: 10.0, pull: uncertified, steps: null}}
  pulls_frontier:
    algo: safe_lsdpg
    hyperparams: {shield: {target: actor, coef: 10.0, pull: uncertified, steps: 16}}
  pulls_optimistic:
    algo: safe_lsdpg
    hyperparams: {shield: {target: actor, coef: 10.0, pull: uncertified, steps: null}, exploration: {optimism: 0.5}}
  both_none:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 10.0, pull: uncertified, steps: null}}
  both_frontier:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 10.0, pull: uncertified, steps: 16}}
  both_optimistic:
    algo: safe_lsdpg
    hyperparams: {shield: {target: executed, coef: 10.0, pull: uncertified, steps: null}, exploration: {optimism: 0.5}}
  proposed_none:
    algo: safe_lsdpg
    hyperparams: {shield: {target: proposed, coef: 0.0, steps: null}}
  proposed_frontier:
    algo: safe_lsdpg
    hyperparams: {shield: {target: proposed, coef: 0.0, steps: 16}}
envs:
  CliffEdge-v0: 10000
  HazardPointMass-v1: 15000
