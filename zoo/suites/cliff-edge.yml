# Issue 33: safe improvement on CliffEdge-v0, the task whose margin certificate's constants are exact (a
# mass parked near a cliff edge; the controller approaches at speed 0.3; faster parking is worth up to
# about 30 of return, rushing falls). TD3 and TD3-Lag for the cost of noise, the margin-certified LSDPG
# without and with replayed ways back (SafeLSDPG(certificate={"replay": True})).
#   lipsafe-zoo benchmark --suite cliff-edge -f logs -o benchmarks/results/cliff_edge
name: cliff-edge
seeds: 3
eval_episodes: 20
algos: [controller, reference, td3, td3lag, lsdpg_margin_optimistic_uncertified, lsdpg_margin_replay_uncertified,
  lsdpg_margin_replay_optimistic_uncertified]
variants:
  lsdpg_margin_optimistic_uncertified:  # replay: false since safe_lsdpg's entry turned it on
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: false}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
  lsdpg_margin_replay_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}}
  lsdpg_margin_replay_optimistic_uncertified:
    algo: safe_lsdpg
    hyperparams: {certificate: {margin: env, replay: true}, shield: {target: actor, steps: null, coef: 10.0, pull: uncertified}, exploration: {optimism: 0.5}}
envs:
  CliffEdge-v0: 10000
