# The virtual rows (the critic's interval term) in SafeLSDPG, which inherits them: CliffEdge-v0 at its zoo
# entry (the margin certificate, shield target proposed) without them (virtual_weight 0), against the suite
# safe-improvement-default's safe_lsdpg cells (the same entry, seeds and budget, with them). Suite
# virtual-rows measured them inert on Pendulum-v1.
#   lipsafe-zoo benchmark --suite virtual-rows-safe -o benchmarks/results/virtual_rows_safe   (resumable)
name: virtual-rows-safe
seeds: 5
eval_episodes: 20
algos: [safe_lsdpg_no_virtual]
variants:
  safe_lsdpg_no_virtual:
    algo: safe_lsdpg
    hyperparams: {virtual_weight: 0.0}
envs:
  CliffEdge-v0: 10000
