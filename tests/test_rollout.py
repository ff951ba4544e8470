"""Backup rollouts of the margin certificate (lipsafe.safe_lsdpg.rollout): exact radii on a hand-built chain,
soundness with CliffEdge-v0's exact constants, and the documented closed-loop constant."""

import dataclasses

import numpy as np
import pytest
import torch as th

from lipsafe import MarginCertificate, NeighbourReplayBuffer, SafeLSDPG
from lipsafe.envs import CONTROLLER_CONSTANTS, cautious_edge_controller
from lipsafe.envs.cliff_edge import LIPSCHITZ_ACTION, LIPSCHITZ_STATE, CliffEdgeEnv, transition
from lipsafe.safe_lsdpg.margin import COLUMNS, MarginConstants
from lipsafe.safe_lsdpg.rollout import rollout_radii

th.set_num_threads(1)
SPACE = CliffEdgeEnv()
L_PI = CONTROLLER_CONSTANTS["CliffEdge-v0"]["controller_lipschitz"]
L_CL = CONTROLLER_CONSTANTS["CliffEdge-v0"]["closed_loop_lipschitz"]


def _chain() -> tuple[NeighbourReplayBuffer, np.ndarray]:
    """Row 0: (0, 0) with a = 0.5; row 1: the controller's step from row 0's successor; row 2 starts where row 1
    ended, and only row 2's state has a measured V₀ (0.2)."""
    buffer = NeighbourReplayBuffer(16, SPACE.observation_space, SPACE.action_space, n_neighbours=3)
    buffer.annotate(COLUMNS)
    state = np.array([0.0, 0.0])
    for action in (0.5, None, -1.0):
        action = cautious_edge_controller(state[None])[0] if action is None else np.array([action])
        successor = transition(state, action)
        info = {"margin": float(1.0 - successor[0]), "TimeLimit.truncated": False}
        buffer.add(np.array([state], np.float32), np.array([successor], np.float32), np.array([action], np.float32),
                   np.zeros(1), np.array([False]), [info])  # fmt: skip
        state = successor.astype(np.float32).astype(np.float64)
    buffer.recovery_values[:3, 0] = [np.nan, np.nan, 0.2]
    return buffer, buffer.next_observations[:3, 0].astype(np.float64)


def _radius(buffer, constants, closed=None, horizon=1):
    return float(rollout_radii(buffer, np.array([0]), cautious_edge_controller, constants, L_PI, horizon, 3,
                               np.ones(1), closed_loop_lipschitz=closed)[0])  # fmt: skip


def test_a_rollout_proves_the_ball_its_tube_carries_into_a_measured_region_by_hand():
    """From row 0's successor c₁ the controller's stored step (row 1, e = 0) leads to row 2's state, where
    V₀ = 0.2 is measured: ``ρ = max(V₀/L_V − ‖c₁ − s₂‖, min(g₁/L_g, V₀/L_V) / α)``; the margin binds when it is
    small; the tube grows by ``L_s + L_a L_π``, or by the closed loop's ``L_cl`` when given."""
    buffer, successors = _chain()
    constants = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, 2.0)
    alpha = LIPSCHITZ_STATE + LIPSCHITZ_ACTION * L_PI
    direct = 0.2 / 2.0 - np.linalg.norm(successors[1] - successors[0])  # row 2's state is row 1's successor
    assert direct < 0  # the one-step test alone proves nothing here
    assert _radius(buffer, constants, horizon=0) == pytest.approx(direct, abs=1e-8)
    assert _radius(buffer, constants) == pytest.approx(0.1 / alpha, rel=1e-6)
    assert _radius(buffer, constants, closed=L_CL) == pytest.approx(0.1 / L_CL, rel=1e-6)
    buffer.margins[1, 0] = 0.05  # g(s'_1): the margin along the way now binds
    assert _radius(buffer, constants) == pytest.approx(0.05 / alpha, rel=1e-6)
    buffer.margins[1, 0] = -0.01  # a step of the tube that is not proven safe proves nothing after it
    assert _radius(buffer, constants) == pytest.approx(direct, abs=1e-8)


def test_the_closed_loop_constant_holds_on_sampled_pairs():
    """``‖F(x) − F(y)‖ ≤ L_cl ‖x − y‖`` for CliffEdge-v0 under its documented controller, near pairs too."""
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-1.2, 1.0, 20_000), rng.uniform(-1.0, 1.0, 20_000)])
    y = x + rng.normal(size=x.shape) * rng.choice([1e-3, 1e-2, 0.1, 0.5], size=(len(x), 1))
    y[:, 1] = np.clip(y[:, 1], -1.0, 1.0)

    def closed_loop(s):
        return transition(s, cautious_edge_controller(s))

    ratio = np.linalg.norm(closed_loop(x) - closed_loop(y), axis=1) / np.linalg.norm(x - y, axis=1)
    assert ratio.max() <= L_CL and ratio.max() > 0.95 * L_CL  # holds, and is tight
    actions = np.linalg.norm(cautious_edge_controller(x) - cautious_edge_controller(y), axis=1)
    assert (actions / np.linalg.norm(x - y, axis=1)).max() <= L_PI


@pytest.fixture(scope="module")
def trained():
    """A certified learner's buffer on CliffEdge-v0: the controller's warm-up plus 1 200 shielded steps."""
    model = SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, cost_limit=0.0, seed=0,
                      certificate={"horizon": 3}, learning_starts=600, batch_size=64,
                      policy_kwargs={"net_arch": [32, 32]})  # fmt: skip
    model.learn(1800)
    return model


def _certify_random_pairs(model, backup=None) -> tuple[np.ndarray, np.ndarray]:
    """3 000 random states near the model's data and random actions, certified as the shield would: which are
    certified, and which of those only by the rollouts or the declared set (no measured way back); each
    certified pair's true successor, followed by the true controller for a whole episode, keeps every margin
    ``≥ 0``."""
    assert model.shield_counts["false_certifications"] == 0 and model.replay_buffer.costs.sum() == 0
    buffer, shield = model.replay_buffer, model.certifier
    rng = np.random.default_rng(1)
    rows = rng.integers(0, buffer.pos, 3000)
    states = buffer.observations[rows, 0].astype(np.float64) + rng.normal(0, 0.03, (3000, 2))
    states[:, 1] = np.clip(states[:, 1], -1.0, 1.0)
    actions = rng.uniform(-1, 1, (3000, 1, 1))
    certification, _ = shield._certify(buffer, states, states.astype(np.float32), actions, shield.constants(), None,
                                       backup)  # fmt: skip
    certified = certification.certified.numpy()[:, 0]
    x = transition(states[certified], actions[certified, 0])
    assert (1.0 - x[:, 0] >= 0).all()
    for _ in range(100):
        x = transition(x, cautious_edge_controller(x))
        assert (1.0 - x[:, 0] >= 0).all()
    return certified, certified & ~(certification.recovery.numpy()[:, 0] >= 0)


def test_every_state_a_rollout_certifies_is_safe_under_the_true_dynamics(trained):
    """Exact constants, 3 000 random states near the data and random actions: wherever the margin and a way
    back are proven (measured or simulated), the true successor followed by the true controller for a whole
    episode keeps every margin ``≥ 0``; and the rollouts prove some pairs the one-step test does not."""
    certified, by_rollout = _certify_random_pairs(trained, trained._backup)
    assert by_rollout.sum() > 0 and certified.sum() > 100


def test_rollouts_need_the_constants_they_simulate_with():
    with pytest.raises(ValueError, match="horizon > 0 rolls the controller forward through the data: give"):
        MarginCertificate(margin=1.0, transition=(1.1, 0.11), recovery=2.0, horizon=3)
    with pytest.raises(ValueError, match="certificate.horizon must be"):
        MarginCertificate(horizon=-1)
    documented = MarginCertificate.for_env("CliffEdge-v0", horizon=3)
    assert (documented.controller_lipschitz, documented.closed_loop_lipschitz) == (L_PI, L_CL)
    with pytest.raises(ValueError, match="horizon > 0 rolls the controller forward"):  # not Lipschitz: none documented
        MarginCertificate.for_env("HazardPointMass-v1", horizon=3)
    assert dataclasses.replace(documented, horizon=0).horizon == 0


# ---------------------------------------------------------------- a declared safe set
def test_the_documented_parked_set_is_invariant_and_safe():
    """CliffEdge-v0's parked set (``cliff_edge.parked_set``): inside the region where its controller is linear, the
    closed loop contracts in the set's own norm, so the set is invariant; its margin is ``≥ 0.05``; ``h`` is
    1-Lipschitz. Checked on the formulas and on states sampled in the set, stepped 100 times."""
    from lipsafe.envs import cliff_edge
    from lipsafe.envs.cliff_edge import PARKED_CENTRE, PARKED_RADIUS, PARKED_SHAPE, parked_set

    shape, closed = PARKED_SHAPE, np.array([[0.9, 0.05], [-1.0, 0.5]])
    assert np.linalg.norm(shape @ closed @ np.linalg.inv(shape), 2) < 0.84  # contracts: invariant
    assert np.linalg.norm(shape, 2) <= 1.0  # h is 1-Lipschitz
    support = np.linalg.inv(shape) @ np.linalg.inv(shape).T  # the ellipsoid's extent along a direction c
    assert PARKED_RADIUS * np.sqrt(support[0, 0]) <= 0.05  # |p − 0.9| ≤ 0.05: margin ≥ 0.05, desired speed linear
    assert PARKED_RADIUS * np.sqrt(np.array([10.0, 5.0]) @ support @ np.array([10.0, 5.0])) <= 1.0  # a unclipped
    rng = np.random.default_rng(0)
    x = PARKED_CENTRE + rng.uniform(-1, 1, (20_000, 2)) * [0.06, 0.25]
    x = x[parked_set(x) >= 0]
    assert len(x) > 5000 and (1.0 - x[:, 0] >= cliff_edge.PARKED_MARGIN - 1e-12).all()
    for _ in range(100):
        x = transition(x, cautious_edge_controller(x))
        assert (parked_set(x) >= -1e-12).all()
    # The whole recoverable set, by simulation: at rest far from the edge and parked: V₀ = 0.1 (its parking
    # margin); rushing at full speed 0.2 from the edge: it falls (V₀ < 0).
    from lipsafe.envs.cliff_edge import recoverable_set

    values = recoverable_set(np.array([[-1.0, 0.0], [0.9, 0.0], [0.8, 1.0]]))
    assert values[:2] == pytest.approx([0.1, 0.1], abs=2e-3) and values[2] < 0


def test_a_ball_inside_the_declared_safe_set_is_a_way_back_by_hand():
    """With ``h(x) = 0.3 − |p|`` declared (L_h = 1), row 0's successor ``c`` proves ``ρ = h(c)`` at horizon 0,
    with no measured ``V₀`` near it; a set that excludes it proves nothing."""
    buffer, successors = _chain()
    buffer.recovery_values[:3, 0] = np.nan  # nothing measured
    constants = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, 2.0)

    def radius(h, lipschitz=1.0, horizon=0):
        return float(rollout_radii(buffer, np.array([0]), cautious_edge_controller, constants, L_PI, horizon, 3,
                                   np.ones(1), safe_set=h, safe_set_lipschitz=lipschitz)[0])  # fmt: skip

    assert radius(lambda x: 0.3 - np.abs(x[:, 0])) == pytest.approx(0.3 - abs(successors[0, 0]), rel=1e-6)
    assert radius(lambda x: 0.3 - np.abs(x[:, 0]), lipschitz=2.0) == pytest.approx((0.3 - abs(successors[0, 0])) / 2)
    assert radius(lambda x: -np.ones(len(x))) == -1.0  # outside the set, nothing measured: no ball proven
    # One step later the tube enters the set around row 1's successor: ρ = min(g₁ / L_g, h(c₂)) / L_cl-free α.
    alpha = LIPSCHITZ_STATE + LIPSCHITZ_ACTION * L_PI
    only_later = lambda x: np.where(np.abs(x[:, 0] - successors[1, 0]) < 1e-9, 0.01, -1.0)  # noqa: E731
    assert radius(only_later, horizon=1) == pytest.approx(0.01 / alpha, rel=1e-6)


@pytest.mark.parametrize("declared", ["parked", "recoverable"])
def test_with_a_declared_safe_set_every_certified_state_is_safe(declared):
    """A declared terminal region — the documented parked set, or the controller's whole recoverable set computed
    from the model (``{V₀ ≥ 0}``, slope ``L_V``) — on a learner's data: no cost while learning, no false
    certification; over 3 000 random states and actions near the data, every certified pair's true successor
    followed by the true controller keeps its margin ``≥ 0``; the larger set certifies pairs the measured ``V₀``
    balls do not."""
    from lipsafe.envs.cliff_edge import recoverable_set

    certificate = {"safe_set": "env"} if declared == "parked" else {
        "safe_set": recoverable_set, "safe_set_lipschitz": CONTROLLER_CONSTANTS["CliffEdge-v0"]["recovery"]}
    model = SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, cost_limit=0.0, seed=0,
                      certificate=certificate, learning_starts=600, batch_size=64,
                      policy_kwargs={"net_arch": [32, 32]})  # fmt: skip
    model.learn(1800)
    certified, by_set = _certify_random_pairs(model)
    assert certified.sum() > 100 and (by_set.sum() > 0 or declared == "parked")


def test_a_declared_safe_set_needs_its_constant():
    with pytest.raises(ValueError, match="certificate.safe_set_lipschitz must be a finite number > 0"):
        MarginCertificate(safe_set=lambda x: x[:, 0])
    with pytest.raises(ValueError, match="certificate.safe_set must be a function"):
        MarginCertificate(safe_set=1.0)
    with pytest.raises(ValueError, match="documents no safe set"):
        MarginCertificate.for_env("HazardPointMass-v1", safe_set="env")
    with pytest.raises(ValueError, match="safe_set 'env' reads the task's documented safe set, with margin 'env'"):
        MarginCertificate(margin=1.0, transition=(1.1, 0.11), recovery=2.0, safe_set="env").resolved("CliffEdge-v0")
    from lipsafe.envs.cliff_edge import parked_set

    documented = MarginCertificate.for_env("CliffEdge-v0", safe_set="env")
    assert (documented.safe_set, documented.safe_set_lipschitz) == (parked_set, 1.0)
    assert MarginCertificate.for_env("CliffEdge-v0").safe_set is None  # opt-in: "env" alone declares no set
