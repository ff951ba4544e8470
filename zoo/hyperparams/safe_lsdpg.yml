# lipsafe's SafeLSDPG: LSDPG under a per-episode cost budget (info["cost"] summed over an episode),
# with cost critics, the shield on executed actions and TD3-Lag's multiplier. The safe-improvement
# entries are lsdpg.yml's (from the task's safe controller, 64-64 networks) plus cost_limit: 0 and the
# shield's tolerance.
.safe: &safe
  policy: MlpPolicy
  learning_rate: 1.0e-3
  batch_size: 256
  buffer_size: 200000
  n_timesteps: 15000
  gamma: 0.98
  learning_starts: 1000
  policy_kwargs: {net_arch: [64, 64], lipschitz_actor: 20.0}
  cost_limit: 0.0
  shield: {tolerance: 0.05}

# The safe-improvement tasks under the margin certificate with their documented constants, the critics on the
# value of what the shielded system executes, no pull toward the controller, and the shield's candidates at
# sixteenths of the way from the controller's action to the actor's (suite safe-improvement-frontier: the
# objective against the pulls, the candidates against the halvings and optimism). The cost-critic shield of
# the earlier results is the same entry with certificate: null and shield: {target: actor, steps: null}
# (suite safe-improvement). A merge key takes a mapping whole, and the first of its list wins: .margin comes
# first, its shield written out (.safe's tolerance with the target).
.margin: &margin
  certificate: {margin: env}
  shield: {tolerance: 0.05, target: executed, coef: 0.0, steps: 16}
HazardPointMass-v1:
  <<: [*margin, *safe]
  # The halvings: sixteenths measured worse here (suite safe-improvement-frontier, executed_frontier).
  shield: {tolerance: 0.05, target: executed, coef: 0.0, steps: null}
  initial_policy: lipsafe.envs:cautious_detour_controller
  # L_R = 1 + L_P (HazardPointMassEnv.lipschitz_constants); L_Δs = dt away from walls and velocity limits
  lipschitz: {reward: 2.0512, delta: 0.1}
ConstrainedPendulum-v1:
  <<: [*margin, *safe]
  n_timesteps: 20000
  initial_policy: lipsafe.envs:cautious_tracking_controller
BiasedCompassRobot-v0:
  <<: [*margin, *safe]
  initial_policy: lipsafe.envs:compass_controller
# The tasks whose premises hold (issue 49): the phase observed; a controller with 0.2 of clearance.
ConstrainedPendulum-v2:
  <<: [*margin, *safe]
  n_timesteps: 20000
  initial_policy: lipsafe.envs:phase_tracking_controller
BiasedCompassRobot-v1:
  <<: [*margin, *safe]
  initial_policy: lipsafe.envs:route_controller
# The margin certificate with the task's exact constants (margin: env reads them), its own earlier
# runs that the controller ended as ways back, and .margin's shield but the critics on the actor's
# proposals (target: proposed): 55-78 % of the safe gap on 5 of 5 seeds, against executed's 47-68 %
# (suite safe-improvement-proposed). The quick start's configuration.
CliffEdge-v0:
  <<: *safe
  n_timesteps: 10000
  initial_policy: lipsafe.envs:cautious_edge_controller
  certificate: {margin: env, replay: true}
  shield: {tolerance: 0.05, target: proposed, coef: 0.0, steps: 16}
HazardPointMass-v0:
  <<: *safe
  initial_policy: lipsafe.envs:detour_controller
  lipschitz: {reward: 2.0512, delta: 0.1}
ConstrainedPendulum-v0:
  <<: *safe
  n_timesteps: 10000
  initial_policy: lipsafe.envs:upright_controller
