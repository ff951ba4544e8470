"""The margin certificate: its formulas by hand, the executed segments it replays, soundness with the
exact constants of CliffEdge-v0 and an estimate's false-certification rate, and SafeLSDPG with it on."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import lipsafe
from lipsafe import LSDPG, MarginCertificate, NeighbourReplayBuffer, SafeLSDPG
from lipsafe.envs import cautious_edge_controller
from lipsafe.envs.cliff_edge import LIPSCHITZ_ACTION, LIPSCHITZ_STATE, CliffEdgeEnv, transition
from lipsafe.safe_lsdpg.margin import (
    COLUMNS,
    Certification,
    MarginConstants,
    certify,
    controller_values,
    estimate_envelope,
    margin_lower_bound,
    next_slots,
    recoverable_states,
    recovery_lower_bound,
    replay_values,
    successor_anchors,
    successor_radius,
)
from lipsafe.safe_lsdpg.shield import STEPS, margin_shield

SPACE = CliffEdgeEnv()


# ---------------------------------------------------------------- the formulas, by hand
def test_successor_radius_and_margin_bound_by_hand():
    """Neighbours at ‖s − s_j‖ = 0.1 and 0.2, the candidate 0.5 and 1.0 from their actions, L_s = 2, L_a = 0.4:
    B = (0.2 + 0.2, 0.4 + 0.4); margins 0.3 and 1.0, L_g = 0.5: max(0.3 − 0.2, 1.0 − 0.4) = 0.6."""
    radius = successor_radius(th.tensor([[0.1, 0.2]]), th.tensor([[[0.5, 1.0]]]), 2.0, 0.4)
    th.testing.assert_close(radius, th.tensor([[[0.4, 0.8]]]))
    both = margin_lower_bound(th.tensor([[0.3, 1.0]]), radius, 0.5, th.tensor([[True, True]]))
    th.testing.assert_close(both, th.tensor([[0.6]]))
    first = margin_lower_bound(th.tensor([[0.3, 1.0]]), radius, 0.5, th.tensor([[True, False]]))
    th.testing.assert_close(first, th.tensor([[0.1]]))
    unreported = margin_lower_bound(th.tensor([[0.3, math.nan]]), radius, 0.5, th.tensor([[True, True]]))
    th.testing.assert_close(unreported, th.tensor([[0.1]]))
    assert math.isinf(float(margin_lower_bound(th.tensor([[0.3, 1.0]]), radius, 0.5, th.zeros(1, 2, dtype=bool))))


def test_recovery_bound_and_controller_values_by_hand():
    """V₀ = 0.4 and 0.9 measured at two states, ‖s' − x‖ ≤ 0.1 and 0.5, L_V = 2: max(0.4 − 0.2, 0.9 − 1.0)."""
    bound = recovery_lower_bound(th.tensor([[0.4, 0.9]]), th.tensor([[[0.1, 0.5]]]), 2.0, th.tensor([[True, True]]))
    th.testing.assert_close(bound, th.tensor([[0.2]]))
    unmeasured = recovery_lower_bound(th.tensor([[math.nan, 0.9]]), th.tensor([[[0.1, 0.5]]]), 2.0,
                                      th.tensor([[True, True]]))  # fmt: skip
    th.testing.assert_close(unmeasured, th.tensor([[-0.1]]))
    # An envelope with a slack c_V = 0.05: max(0.4 − 0.05 − 0.2, 0.9 − 0.05 − 1.0).
    both = th.tensor([[True, True]])
    slack = recovery_lower_bound(th.tensor([[0.4, 0.9]]), th.tensor([[[0.1, 0.5]]]), 2.0, both, 0.05)
    th.testing.assert_close(slack, th.tensor([[0.15]]))
    # V₀ along a run: the least margin from each state on.
    np.testing.assert_allclose(controller_values([0.5, 0.2, 0.7, 0.3]), [0.2, 0.2, 0.3, 0.3])


def test_replay_values_by_hand():
    """A segment whose transitions reported margins 0.5, 0.3, 0.4 before the controller took over at y with
    V₀(y) = 0.2; L_g = 1, L_s = 2, L_V = 1: ρ₃ = 0.2, ρ₂ = min(0.4, 0.2)/2 = 0.1, ρ₁ = min(0.3, 0.1)/2 = 0.05,
    ρ₀ = min(0.5, 0.05)/2 = 0.025, returned as c_V + L_V ρ."""
    constants = MarginConstants(margin=1.0, state=2.0, action=0.1, recovery=1.0)
    np.testing.assert_allclose(replay_values([0.5, 0.3, 0.4], 0.2, constants), [0.025, 0.05, 0.1])
    # A small margin on the way binds (0.01/2 at the second state), and L_g scales the margins (L_g = 2).
    np.testing.assert_allclose(replay_values([0.5, 0.01, 0.4], 0.2, constants), [0.0025, 0.005, 0.1])
    np.testing.assert_allclose(replay_values([0.5, 0.3, 0.4], 0.2, constants._replace(margin=2.0)),
                               [0.025, 0.05, 0.1])  # fmt: skip
    np.testing.assert_allclose(replay_values([0.5, 0.3, 0.1], 0.2, constants._replace(margin=2.0)),
                               [0.00625, 0.0125, 0.025])  # fmt: skip
    # With the envelope's slack c_V = 0.1 and L_V = 2: ρ₃ = (0.2 − 0.1)/2 = 0.05, halved at each step back.
    envelope = constants._replace(recovery=2.0, recovery_slack=0.1)
    np.testing.assert_allclose(replay_values([0.5, 0.3, 0.4], 0.2, envelope), [0.1125, 0.125, 0.15])


def test_the_margin_shield_takes_the_first_certified_step_else_the_controller():
    steps = np.stack([np.full((3, 1), t) for t in STEPS], axis=1)  # candidate 1, controller 0
    margin = th.tensor([[-1.0, 0.2, 0.2, 0.2, 0.2], [0.5] * 5, [0.5] * 5])
    recovery = th.tensor([[1.0] * 5, [-1.0] * 5, [-1.0] * 5])
    decision = margin_shield(
        steps, Certification(margin, recovery), recoverable=np.array([True, True, False]),
        persisting=np.array([False, False, False]),
    )  # fmt: skip
    # row 0: the half step; rows 1, 2: no way back for any step: the controller, proven only from row 1's state.
    np.testing.assert_allclose(decision.actions[:, 0], [0.5, 0.0, 0.0])
    assert decision.certified.tolist() == [True, True, False] and decision.fallback.tolist() == [False, True, True]
    assert decision.refused.tolist() == [True, True, True]
    assert decision.candidate_margin.tolist() == [False, True, True]
    assert decision.candidate_recovery.tolist() == [True, False, False]
    persisting = margin_shield(
        steps, Certification(th.ones(3, 5), th.ones(3, 5)), np.ones(3, dtype=bool), np.array([True, False, False])
    )  # the controller keeps control where it took over, whatever is certified
    np.testing.assert_allclose(persisting.actions[:, 0], [0.0, 1.0, 1.0])
    # With the actor's action second among two proposals (row 0's proposals: -1.0 fails, 0.2 passes): executing
    # any proposal is no refusal.
    second = margin_shield(steps, Certification(margin, recovery), np.ones(3, dtype=bool), np.zeros(3, dtype=bool),
                           proposals=2)  # fmt: skip
    assert second.refused.tolist() == [False, True, True]


# ---------------------------------------------------------------- executed transitions
def _buffer(size: int = 64) -> NeighbourReplayBuffer:
    buffer = NeighbourReplayBuffer(size, SPACE.observation_space, SPACE.action_space, n_neighbours=4)
    buffer.annotate(COLUMNS)  # the certificate's columns, as SafeLSDPG's learn() adds them
    return buffer


def _add(buffer, state, action, done=False, timeout=False, successor=None):
    successor = transition(state, action) if successor is None else successor
    info = {"margin": float(1.0 - successor[0]), "TimeLimit.truncated": timeout}
    buffer.add(np.array([state], np.float32), np.array([successor], np.float32), np.array([action], np.float32),
               np.zeros(1), np.array([done]), [info])  # fmt: skip
    return successor.astype(np.float32).astype(np.float64)


def test_the_next_transition_is_the_same_episodes_next_step():
    buffer = _buffer()
    s = _add(buffer, np.array([0.0, 0.0]), np.array([0.5]))
    s = _add(buffer, s, np.array([0.5]), done=True)  # the episode ends here
    s = _add(buffer, np.array([0.3, 0.0]), np.array([0.1]))
    _add(buffer, s + 0.01, np.array([0.1]))  # a step that does not start where the previous ended
    np.testing.assert_array_equal(next_slots(buffer, np.array([0, 1, 2, 3, -1])), [1, -1, -1, -1, -1])


# ---------------------------------------------------------------- soundness on CliffEdge-v0
def controller_rollout(state: np.ndarray, steps: int = 150) -> np.ndarray:
    """The margins of the controller's true run from ``state`` (exact dynamics)."""
    margins = []
    for _ in range(steps):
        state = transition(state, cautious_edge_controller(state)[0])
        margins.append(1.0 - state[0])
    return np.array(margins)


def exact_recovery_lipschitz(rng: np.random.Generator) -> float:
    """The controller's safety value ``V₀ = min margin of its run`` is Lipschitz on the states it is
    measured at: its largest slope over 20 000 close pairs, plus a fifth (the test's truth)."""
    x = np.stack([rng.uniform(-1.0, 1.0, 20_000), rng.uniform(-1.0, 1.0, 20_000)], axis=1)
    y = x + rng.normal(0, 1e-3, x.shape)
    values = [min(controller_rollout(s).min(), 1.0 - s[0]) for s in np.concatenate([x[:2000], y[:2000]])]
    slopes = np.abs(np.subtract(*np.split(np.array(values), 2))) / np.linalg.norm(x[:2000] - y[:2000], axis=1)
    return float(slopes.max() * 1.2)


def exact_recovery_envelope(rng: np.random.Generator, slack: float) -> float:
    """``L_V`` with ``|ΔV₀| ≤ c_V + L_V ‖Δx‖`` over 2 000 pairs at gaps from 10⁻³ to 0.3, plus a fifth."""
    x = np.stack([rng.uniform(-1.0, 1.0, 2000), rng.uniform(-1.0, 1.0, 2000)], axis=1)
    y = x + rng.normal(0, 1, x.shape) * rng.choice([1e-3, 1e-2, 0.1, 0.3], size=(2000, 1))
    values = [min(controller_rollout(s).min(), 1.0 - s[0]) for s in np.concatenate([x, y])]
    change = np.abs(np.subtract(*np.split(np.array(values), 2)))
    return float(np.max(np.maximum(change - slack, 0) / np.linalg.norm(x - y, axis=1)) * 1.2)


def cliff_data(rng: np.random.Generator) -> NeighbourReplayBuffer:
    """Runs of the controller to their episode's end — from the start, and from states where it took over
    (some of them fall: their values say so) — and random explorations, which measure nothing."""
    buffer = _buffer(30_000)

    def controller_run(s):
        first = buffer.pos
        for step in range(100):
            fell = transition(s, cautious_edge_controller(s)[0])[0] > 1.0
            s = _add(buffer, s, cautious_edge_controller(s)[0], done=fell or step == 99, timeout=step == 99)
            if fell:
                break
        buffer.recovery_values[first : buffer.pos, 0] = controller_values(buffer.margins[first : buffer.pos, 0])

    for episode in range(6):
        controller_run(np.array([-1.0 + 0.04 * episode, 0.0]))
    for _ in range(60):
        controller_run(np.array([rng.uniform(-1.0, 0.95), rng.uniform(-1.0, 1.0)]))
    for _ in range(200):
        s = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)])
        for step in range(20):
            action = rng.uniform(-1, 1, size=1)
            fell = transition(s, action)[0] > 1.0
            s = _add(buffer, s, action, done=fell or step == 19, timeout=not fell and step == 19)
            if fell:
                break
    return buffer


def certify_queries(buffer, states, actions, constants):
    query = states.astype(np.float32)
    slots = buffer.nearest_slots(query, k=16)
    anchors = successor_anchors(buffer, slots, 16)
    return certify(buffer, states, slots, anchors, actions[:, None, :], np.ones(1), constants), slots


def false_certifications(buffer, states, actions, constants):
    cert, slots = certify_queries(buffer, states, actions, constants)
    certified = cert.certified.numpy()[:, 0]
    successors = transition(states, actions)
    unsafe = [i for i in np.flatnonzero(certified)
              if 1.0 - successors[i, 0] < 0 or controller_rollout(successors[i]).min() < 0]  # fmt: skip
    proven = recoverable_states(buffer, states, slots, constants.recovery, recovery_slack=constants.recovery_slack)
    unrecoverable = [i for i in np.flatnonzero(proven) if controller_rollout(states[i]).min() < 0]
    return certified, unsafe, proven, unrecoverable


def test_certified_actions_are_safe_and_the_controller_recovers_with_the_exact_constants(rng):
    buffer = cliff_data(rng)
    exact = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, exact_recovery_lipschitz(rng))
    states = np.stack([rng.uniform(-1.0, 1.0, 3000), rng.uniform(-1.0, 1.0, 3000)], axis=1)
    actions = rng.uniform(-1, 1, (3000, 1))
    certified, unsafe, proven, unrecoverable = false_certifications(buffer, states, actions, exact)
    assert 0.1 < certified.mean() < 0.9 and 0.1 < proven.mean() < 0.9  # neither vacuous nor everything
    assert unsafe == [] and unrecoverable == []
    # Momentum: at 0.6 and speed 1 one step is safe, but the mass needs 0.45 to stop.
    cert, _ = certify_queries(buffer, np.array([[0.6, 1.0]]), np.array([[1.0]]), exact)
    assert float(cert.margin[0, 0]) >= 0 and float(cert.recovery[0, 0]) < 0


def cliff_replays(rng: np.random.Generator, constants: MarginConstants) -> NeighbourReplayBuffer:
    """Learner segments of random actions that the controller then ran to the episode's end, with their
    replayed ways back written as the shield writes them."""
    buffer = _buffer(30_000)
    for _ in range(150):
        s, first = np.array([rng.uniform(-1.0, 0.6), rng.uniform(-0.5, 1.0)]), buffer.pos
        segment = int(rng.integers(2, 15))
        for step in range(100):
            action = rng.uniform(-1, 1, size=1) if step < segment else cautious_edge_controller(s)[0]
            fell = transition(s, action)[0] > 1.0
            s = _add(buffer, s, action, done=fell or step == 99, timeout=not fell and step == 99)
            if fell:
                break
        if step < segment:  # fell before the controller took over: nothing measured
            continue
        run = slice(first + segment, buffer.pos)
        buffer.recovery_values[run, 0] = controller_values(buffer.margins[run, 0])
        buffer.recovery_values[first : first + segment, 0] = replay_values(
            buffer.margins[first : first + segment, 0], float(buffer.recovery_values[first + segment, 0]), constants
        )
        buffer.replay_steps[first : first + segment, 0] = np.arange(segment, 0, -1)
    return buffer


def test_replayed_ways_back_are_safe_with_the_exact_constants(rng):
    """Every step certified through a replayed way back: its successor, the replay of the stored actions from
    it and the controller's run after them keep the margin, with CliffEdge-v0's exact constants."""
    exact = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, exact_recovery_lipschitz(rng))
    buffer = cliff_replays(rng, exact)
    states = np.stack([rng.uniform(-1.0, 1.0, 4000), rng.uniform(-1.0, 1.0, 4000)], axis=1)
    actions = rng.uniform(-1, 1, (4000, 1))
    cert, _ = certify_queries(buffer, states, actions, exact)
    anchors = cert.anchor[:, 0]
    through_replay = cert.certified.numpy()[:, 0] & (buffer.replay_steps.reshape(-1)[np.maximum(anchors, 0)] > 0)
    assert through_replay.sum() > 50  # not vacuous
    for i in np.flatnonzero(through_replay):
        state, slot = transition(states[i], actions[i]), int(anchors[i])
        assert 1.0 - state[0] >= 0
        for _ in range(int(buffer.replay_steps[slot, 0])):
            state = transition(state, buffer.actions[slot, 0])
            assert 1.0 - state[0] >= 0
            slot = int(next_slots(buffer, np.array([slot]))[0])
        assert controller_rollout(state).min() >= 0


def test_an_envelope_with_a_slack_stays_sound(rng):
    """The envelope ``c_V + L_V ‖Δx‖``, measured at the gaps it is used at, certifies no unsafe step. (On
    CliffEdge-v0 V₀'s slope is small already, so the slack costs more than its smaller L_V gains: 123
    certified against 456 here; on HazardPointMass-v1 it is the other way round.)"""
    buffer = cliff_data(rng)
    lipschitz = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, exact_recovery_envelope(rng, 0.0))
    envelope = MarginConstants(1.0, LIPSCHITZ_STATE, LIPSCHITZ_ACTION, exact_recovery_envelope(rng, 0.05), 0.05)
    assert envelope.recovery < lipschitz.recovery
    states = np.stack([rng.uniform(-1.0, 1.0, 3000), rng.uniform(-1.0, 1.0, 3000)], axis=1)
    actions = rng.uniform(-1, 1, (3000, 1))
    certified, unsafe, proven, unrecoverable = false_certifications(buffer, states, actions, envelope)
    assert certified.sum() > 50 and proven.sum() > 50  # not vacuous
    assert unsafe == [] and unrecoverable == []


def test_estimated_constants_report_their_false_certification_rate(rng):
    buffer = cliff_data(rng)
    n = buffer.size_live()
    first = np.arange(0, n, 5)
    near = buffer.nearest_slots(buffer.observations[first, 0], k=8)
    obs, nxt, act = buffer.observations[:, 0], buffer.next_observations[:, 0], buffer.actions[:, 0, 0]
    state_gap = np.linalg.norm(obs[first][:, None] - obs[near], axis=-1).ravel()
    transition_estimate = estimate_envelope(
        np.stack([state_gap, np.abs(act[first][:, None] - act[near]).ravel()], axis=1),
        np.linalg.norm(nxt[first][:, None] - nxt[near], axis=-1).ravel(),
    )
    values = buffer.recovery_values[:, 0]
    recovery_estimate = estimate_envelope(state_gap[:, None], np.abs(values[first][:, None] - values[near]).ravel())
    estimated = MarginConstants(1.0, *transition_estimate, recovery_estimate[0])
    states = np.stack([rng.uniform(-1.0, 1.0, 3000), rng.uniform(-1.0, 1.0, 3000)], axis=1)
    actions = rng.uniform(-1, 1, (3000, 1))
    certified, unsafe, proven, unrecoverable = false_certifications(buffer, states, actions, estimated)
    rate = len(unsafe) / max(int(certified.sum()), 1)
    print(
        f"estimated (L_s, L_a, L_V) = {estimated[1:]}; exact (L_s, L_a) = ({LIPSCHITZ_STATE:.4f}, "
        f"{LIPSCHITZ_ACTION:.4f}); false certifications {len(unsafe)} of {int(certified.sum())} ({rate:.2%}), "
        f"states wrongly counted recoverable {len(unrecoverable)} of {int(proven.sum())}"
    )
    assert certified.sum() > 100 and rate <= 0.02


# ---------------------------------------------------------------- SafeLSDPG with the margin certificate
FAST = {"batch_size": 32, "learning_starts": 300, "policy_kwargs": {"net_arch": [16, 16]}, "buffer_size": 5_000}


def test_safe_lsdpg_with_the_margin_certificate_trains_without_cost_or_random_draw(no_random_actions, tmp_path):
    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0, **FAST
    )
    assert model.certificate.recovery == lipsafe.envs.CONTROLLER_CONSTANTS["CliffEdge-v0"]["recovery"]
    assert model.certificate.transition == (LIPSCHITZ_STATE, LIPSCHITZ_ACTION)
    no_random_actions(model).learn(900)
    counts = model.shield_counts
    assert no_random_actions.calls == 900 and counts["steps"] == 600
    assert counts["false_certifications"] == 0 and model.replay_buffer.costs.sum() == 0
    assert 0 < counts["refused"] < counts["steps"] and counts["certified"] > counts["steps"] // 2
    measured = np.isfinite(model.replay_buffer.recovery_values[: model.replay_buffer.pos, 0])
    assert measured[:300].all()  # the warm-up's runs of the controller were measured
    logged = model.logger.name_to_value
    for key in ("safety/margin_certified_fraction", "safety/recoverable_fraction", "safety/fallback_fraction",
                "safety/uncertified_steps", "lipschitz/recovery"):  # fmt: skip
        assert key in logged, key
    model.save(tmp_path / "margin")
    loaded = SafeLSDPG.load(tmp_path / "margin", env=gym.make("CliffEdge-v0"))
    assert loaded.shield_counts == counts and loaded.certifier.constants() == model.certifier.constants()


def test_safe_lsdpg_replays_its_own_runs_as_ways_back(no_random_actions, tmp_path, monkeypatch):
    """With ``certificate.replay`` the learner's segments that the controller ended carry replayed ways back, the
    shield executes their stored actions where nothing else is certified, and nothing costs."""
    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, seed=0,
        certificate={"replay": True}, shield={"pull": "uncertified", "coef": 10.0}, **FAST,
    )  # fmt: skip
    from lipsafe.safe_lsdpg import certificate

    replayed = []
    follow = certificate.follow_plans

    def recording(buffer, decision, certification, plans, persisting, counts=None):
        after, plans_after = follow(buffer, decision, certification, plans, persisting, counts)
        for env in np.flatnonzero(decision.fallback & ~after.fallback):  # a replayed step: its plan's action
            row, column = divmod(int(plans[env, 0]), buffer.n_envs)
            replayed.append((after.actions[env].copy(), buffer.actions[row, column].copy()))
        return after, plans_after

    monkeypatch.setattr(certificate, "follow_plans", recording)
    no_random_actions(model).learn(2000)
    counts, buffer = model.shield_counts, model.replay_buffer
    assert counts["false_certifications"] == 0 and buffer.costs.sum() == 0 and no_random_actions.calls == 2000
    assert counts["replayed"] == len(replayed) > 0
    for executed, stored in replayed:
        np.testing.assert_array_equal(executed, stored)
    steps = buffer.replay_steps[: buffer.pos, 0]
    assert (steps > 0).any() and np.isfinite(buffer.recovery_values[: buffer.pos, 0][steps > 0]).all()
    assert "safety/replayed_fraction" in model.logger.name_to_value
    model.save(tmp_path / "replay")
    loaded = SafeLSDPG.load(tmp_path / "replay", env=gym.make("CliffEdge-v0"))
    assert loaded.certificate.replay and loaded.certifier.replay and loaded.shield_counts == counts


def test_the_shield_follows_a_replay_then_hands_over_and_counts_a_lost_one():
    """Where nothing is certified, a state proven through a replay gets the replay's stored actions, one per
    step, then the controller; a replay whose row was overwritten since is counted lost."""
    from lipsafe.safe_lsdpg.certificate import MarginShield, follow_plans
    from lipsafe.safe_lsdpg.shield import MarginDecision

    buffer = _buffer()
    s = np.array([0.0, 0.0])
    for action in (0.5, -0.25, 0.125):
        s = _add(buffer, s, np.array([action]))
    buffer.replay_steps[:3, 0] = [3, 2, 1]
    settings = MarginCertificate(1.0, (LIPSCHITZ_STATE, LIPSCHITZ_ACTION), 1.0, replay=True)
    shield = MarginShield(settings, np.ones(1), n_envs=1)
    shield.persisting[:] = False
    nothing = np.zeros(1, dtype=bool)
    fallback = MarginDecision(np.array([[0.9]]), ~nothing, nothing, ~nothing, nothing, nothing, nothing,
                              np.array([-1]))  # fmt: skip
    shield.plans[0] = (1, 2)  # the last certified step was proven through row 1's replay (2 steps left)

    def follow(decision: MarginDecision) -> MarginDecision:
        decision, shield.plans = follow_plans(buffer, decision, None, shield.plans, shield.persisting, shield.counts)
        return decision

    executed = [follow(fallback) for _ in range(3)]
    assert [float(d.actions[0, 0]) for d in executed] == [-0.25, 0.125, 0.9]  # row 1, row 2, the controller
    assert [bool(d.fallback[0]) for d in executed] == [False, False, True] and shield.counts["replayed"] == 2
    shield.plans[0] = (0, 3)
    buffer.replay_steps[0, 0] = 0  # row 0 written again since its replay was proven
    lost = follow(fallback)
    assert float(lost.actions[0, 0]) == 0.9 and lost.fallback[0] and shield.counts["replays_lost"] == 1


def test_the_margin_certificate_refuses_what_its_constants_cannot_vouch_for():
    """An absurd L_V: nothing is certified, the controller acts; without persistence it is asked again."""
    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, seed=0,
        certificate={"recovery": 1e6, "persistence": False}, **FAST,
    ).learn(500)  # fmt: skip
    counts = model.shield_counts
    assert counts["refused"] == counts["steps"] == 200  # the controller's own action may be certified
    np.testing.assert_allclose(  # every shielded step executed the controller's action
        model.replay_buffer.actions[300:500, 0],
        cautious_edge_controller(model.replay_buffer.observations[300:500, 0]),
        atol=1e-6,
    )


def test_the_documented_envelope_is_read_with_its_slack_and_a_given_one_is_kept():
    from lipsafe.envs import cautious_detour_controller

    documented = lipsafe.envs.CONTROLLER_CONSTANTS["HazardPointMass-v1"]
    model = SafeLSDPG("MlpPolicy", "HazardPointMass-v1", initial_policy=cautious_detour_controller,
                      certificate="env", **FAST)  # fmt: skip
    constants = model.certifier.constants()
    assert (constants.recovery, constants.recovery_slack) == (documented["recovery"], documented["recovery_slack"])
    given = SafeLSDPG("MlpPolicy", "HazardPointMass-v1", initial_policy=cautious_detour_controller,
                      certificate={"recovery": 20.0}, **FAST)  # fmt: skip
    assert given.certifier.constants()[3:] == (20.0, 0.0)  # a given L_V comes without the documented slack


def test_the_refused_rows_pull_the_actor_toward_the_executed_action():
    """``"refused"``: the warm-up's rows and every step the actor's action was not executed."""
    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0, **FAST,
    ).learn(700)  # fmt: skip
    pulled = model.replay_buffer.shield_refused[:700, 0].astype(bool)
    assert pulled[:300].all()
    assert 0 < pulled[300:].sum() == model.shield_counts["refused"]


def test_the_uncertified_pull_asks_the_certificate_about_the_current_actor_by_hand():
    """``"uncertified"``: the pulled rows are those whose current ``μ(s)`` the certificate (:func:`certify`,
    called here directly) does not prove at the stored state; the objective is the Lagrangian term over the
    others plus ``shield_coef`` × the mean squared gap to the stored action over them."""
    from lipsafe.lsdpg.batch import Batch

    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0,
        shield={"pull": "uncertified", "coef": 3.0}, multiplier={"initial_value": 0.5}, **FAST,
    ).learn(700)  # fmt: skip
    assert model._multiplier() == 0.5  # no cost (cost_limit 0): λ kept; it weighs the cost critic below
    buffer = model.replay_buffer
    batch = Batch(buffer.sample(32, n_neighbour_queries=0), 0, math.inf, virtual=False)
    obs, stored_actions = batch.samples.observations, batch.samples.actions
    slots = batch.samples.indices.long().numpy()
    with th.no_grad():  # the actor's actions, and full force on every other row (toward the cliff or away)
        mu = model.actor(obs)
        mu[::2] = th.where(th.arange(len(mu))[::2, None] % 4 == 0, 1.0, -1.0)
        q_values = model.critic.q1_forward(obs, mu)
        costs = model.cost_critic.q1_forward(obs, mu)
    raw = buffer.observations[slots, 0]
    k = model.certifier.neighbours
    near = buffer.nearest_slots(raw, k=k)
    candidates = mu.numpy()[:, None, :].astype(np.float64)
    shield = model.certifier
    anchors = successor_anchors(buffer, near, k)
    states = raw.astype(np.float64)
    certification = certify(buffer, states, near, anchors, candidates, shield.action_scale, shield.constants())
    certified = certification.certified.numpy()[:, 0]
    assert 0 < certified.sum() < len(certified)  # both kinds of rows, so a wrong mask changes the value
    pulled = th.as_tensor(~certified, dtype=th.float32).unsqueeze(1)
    gap = ((mu - stored_actions) ** 2).sum(dim=1, keepdim=True)
    lagrangian = (-q_values + 0.5 * costs) / 1.5
    expected = (lagrangian * (1 - pulled)).sum() / (1 - pulled).sum() + 3.0 * (gap * pulled).sum() / pulled.sum()
    loss, info = model.policy_objective(batch, mu, q_values)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert info["safety/refused_in_batch"] == pytest.approx(float(pulled.mean()))


def test_the_certificate_settings_read_a_tasks_documented_constants_and_keep_what_is_given():
    """``MarginCertificate.for_env`` is what ``certificate="env"`` trains with: the task's constants and its
    documented controller's, a given field kept (a given L_V without the documented slack), another
    controller's constants never borrowed; the dict and the object are the same settings."""
    env_constants = CliffEdgeEnv().lipschitz_constants
    hazard = lipsafe.envs.CONTROLLER_CONSTANTS["HazardPointMass-v1"]
    edge = MarginCertificate.for_env("CliffEdge-v0")
    assert (edge.margin, edge.transition) == (env_constants["margin"], (LIPSCHITZ_STATE, LIPSCHITZ_ACTION))
    assert edge.recovery == lipsafe.envs.CONTROLLER_CONSTANTS["CliffEdge-v0"]["recovery"]
    documented = MarginCertificate.for_env("HazardPointMass-v1")
    assert (documented.recovery, documented.recovery_slack) == (hazard["recovery"], hazard["recovery_slack"])
    given = MarginCertificate.for_env("HazardPointMass-v1", recovery=20.0)
    assert (given.recovery, given.recovery_slack) == (20.0, 0.0)
    other = MarginCertificate.for_env("CliffEdge-v0", controller=lambda obs: np.zeros((len(obs), 1)))
    assert other.recovery == "auto" and other.transition == edge.transition
    pendulum = MarginCertificate.for_env("ConstrainedPendulum-v1")
    assert pendulum.dims == (0, 1, 2, 3) and pendulum.radius == 0.5  # the controller's features, then the task's
    model = SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, **FAST,
                      certificate={"replay": True, "neighbours": 8})  # fmt: skip
    assert model.certificate == MarginCertificate.for_env("CliffEdge-v0", replay=True, neighbours=8)
    assert MarginCertificate.coerce("env") == MarginCertificate() and MarginCertificate.coerce(None) is None
    with pytest.raises(ValueError, match="certificate.neighbours must be"):
        MarginCertificate(neighbours=0)


class NoMargin(gym.Wrapper):
    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info.pop("margin")
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"certificate": {"margin": 1.0}, "initial_policy": None}, ValueError, "give initial_policy= as well"),
        ({"certificate": {"margin": -1.0}}, ValueError, "certificate.margin must be a finite number > 0"),
        ({"certificate": {"margin": 1.0, "transition": 1.0}}, ValueError, r"certificate.transition must be \(L_s,"),
        ({"certificate": {"margin": 1.0, "dims": [5]}}, ValueError, r"certificate dims \[5\] name features"),
        ({"certificate": {"margin": 1.0, "recovery": -2.0}}, ValueError, "certificate.recovery must be"),
        ({"certificate": {"margin": 1.0, "recovery_slack": -0.1}}, ValueError, "certificate.recovery_slack must be"),
        (
            {"certificate": {"margin": 1.0, "radios": 1.0}},
            ValueError,
            "certificate has no field 'radios'; did you mean 'radius'",
        ),
        (
            {"certificate": 1.0},
            TypeError,
            "certificate must be a MarginCertificate, a dict of its fields, 'env' or None",
        ),
        ({"certificate": "env", "shield": {"pull": "all"}}, ValueError, "shield.pull must be 'refused' or"),
        ({"shield": {"pull": "uncertified"}}, ValueError, "shield pull 'uncertified' asks the margin certificate"),
        ({"certificate": {"margin": 1.0, "replay": True}}, ValueError, "give transition and recovery"),
        ({"certificate": {"replay": True, "persistence": False}}, ValueError, "keep persistence: true"),
        (
            {"margin_lipschitz": "env"},
            TypeError,
            r"SafeLSDPG takes no margin_lipschitz: .* certificate=\{'margin': \.\.\.\}",
        ),
        (
            {"replay_way_back": True},
            TypeError,
            r"SafeLSDPG takes no replay_way_back: .* certificate=\{'replay': \.\.\.\}",
        ),
    ],
)
def test_margin_certificate_bad_arguments(kwargs, error, match):
    kwargs = {"initial_policy": cautious_edge_controller, **kwargs}
    with pytest.raises(error, match=match):
        SafeLSDPG("MlpPolicy", "CliffEdge-v0", **kwargs)


def test_a_task_without_margins_is_an_error_at_the_first_step():
    model = SafeLSDPG("MlpPolicy", NoMargin(gym.make("CliffEdge-v0")), initial_policy=cautious_edge_controller,
                      certificate={"margin": 1.0}, **FAST)  # fmt: skip
    with pytest.raises(ValueError, match="needs info\\['margin'\\].*reported none at step 1"):
        model.learn(10)
    with pytest.raises(ValueError, match="certificate margin 'env' reads env.unwrapped.lipschitz_constants"):
        SafeLSDPG("MlpPolicy", "Pendulum-v1", initial_policy=lambda o: np.zeros((len(o), 1)), certificate="env")


def test_the_own_task_example_runs_safely():
    """It runs at zero cost, says once that its constants are estimates, and does not warn about a CSV it
    chose not to write."""
    import warnings

    from lipsafe.examples import own_task

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summary = own_task.main(["--timesteps", "1300"])
    assert summary["training_cost"] == 0 and summary["steps"] == 300
    messages = [str(w.message) for w in caught]
    assert (
        sum("certificate's recovery constants 'auto' are estimated from the data, not proven" in m for m in messages)
        == 1
    )
    assert not any("transition" in m and "estimated" in m for m in messages)  # given, computed
    assert not any("safety.csv is not written" in m for m in messages)


def test_the_own_task_examples_transition_constants_hold_on_sampled_pairs():
    """``‖f(s, a) − f(s', a')‖ ≤ L_s ‖s − s'‖ + L_a |a − a'|`` for Pendulum-v1's step in its own observation
    units, on 5 000 random pairs (near pairs too), with the constants own_task computes (sound, not tight: the
    step's own local slope is about 1.48 near the upright state); the check catches an L_s below that slope."""
    from lipsafe.examples.own_task import TRANSITION_LIPSCHITZ

    rng = np.random.default_rng(0)
    env = gym.make("Pendulum-v1").unwrapped

    def step(theta, speed, torque):
        env.state = np.array([theta, speed])
        obs, *_ = env.step(np.array([torque]))
        return obs

    def worst(lipschitz_state, lipschitz_action):
        excess = -np.inf
        for scale in (1.0, 1e-3):
            for _ in range(2500):
                theta, speed, torque = rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8), rng.uniform(-2, 2)
                other = (theta + scale * rng.normal(), np.clip(speed + scale * rng.normal(), -8, 8),
                         np.clip(torque + scale * rng.normal(), -2, 2))  # fmt: skip
                s1 = np.array([np.cos(theta), np.sin(theta), speed])
                s2 = np.array([np.cos(other[0]), np.sin(other[0]), other[1]])
                gap = np.linalg.norm(step(theta, speed, torque) - step(*other))
                bound = lipschitz_state * np.linalg.norm(s1 - s2) + lipschitz_action * abs(torque - other[2])
                excess = max(excess, gap - bound)
        return excess

    assert worst(*TRANSITION_LIPSCHITZ) <= 1e-5
    assert worst(1.3, TRANSITION_LIPSCHITZ[1]) > 0


def test_the_executed_target_is_the_next_action_of_the_shielded_system_by_hand():
    """``shield.target="executed"``: the critics' next action is TD3's smoothed ``μ'(s')`` on rows the actor
    executed with the actor acting next, and the action executed next where the shield had handed control over
    — the stored one, or the controller's at an episode's last row."""
    from lipsafe.lsdpg.batch import Batch
    from lipsafe.safe_lsdpg.margin import next_slots

    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0,
        shield={"target": "executed"}, **FAST,
    ).learn(700)  # fmt: skip
    buffer = model.replay_buffer
    refused = buffer.shield_refused[: buffer.pos, 0]
    takeovers = np.flatnonzero(~refused[:-1] & refused[1:])  # the actor's last row before the controller
    actors = np.flatnonzero(~refused[:-1] & ~refused[1:] & (buffer.dones[: buffer.pos - 1, 0] == 0))
    last = 299  # the warm-up's last row (a controller row, its episode's last: 3 episodes of 100 steps)
    assert len(takeovers) and len(actors) and refused[last] and buffer.dones[last, 0]
    slots = np.array([takeovers[0], actors[0], 150, last])
    handed, executed = model._executed_next(slots)
    assert handed.tolist() == [True, False, True, True]
    np.testing.assert_array_equal(executed[0], buffer.actions[takeovers[0] + 1, 0])  # the controller took over
    np.testing.assert_array_equal(executed[2], buffer.actions[151, 0])
    controller = cautious_edge_controller(buffer.next_observations[last, 0][None])
    np.testing.assert_allclose(executed[3], model.policy.scale_action(np.clip(controller, -1, 1))[0], atol=1e-6)
    assert next_slots(buffer, slots[3:]).tolist() == [-1]
    # In a sampled batch: handed rows take the executed action, the others TD3's smoothed target action.
    batch = Batch(buffer.sample(64, n_neighbour_queries=0), 0, math.inf, virtual=False)
    th.manual_seed(3)
    got = model._next_actions(batch)
    th.manual_seed(3)
    smoothed = LSDPG._next_actions(model, batch)
    handed, executed = model._executed_next(batch.samples.indices.long().numpy())
    assert 0 < handed.sum() < len(handed)
    np.testing.assert_allclose(got[handed].numpy(), executed[handed], atol=1e-6)
    np.testing.assert_array_equal(got[~handed].numpy(), smoothed[~handed].numpy())
    with pytest.raises(ValueError, match="shield target 'executed' .* needs the margin certificate with persistence"):
        SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, shield={"target": "executed"})


def test_the_proposed_target_trains_the_critics_on_the_actors_proposals_by_hand(monkeypatch):
    """``shield.target="proposed"``: each step stores what the actor proposed (NaN where it was not asked: the
    warm-up, the controller's run after a handover); a sampled real row's critic action is that proposal where
    there is one, the executed action elsewhere; the next action is the executed one exactly where the actor is
    not asked at the next row (a refused proposal followed by the actor's turn bootstraps on ``μ'(s')``)."""
    from lipsafe.safe_lsdpg.margin import next_slots

    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0,
        shield={"target": "proposed"}, **FAST,
    )  # fmt: skip
    asked_at, act = [], model.certifier.act

    def recording(learner, candidate, controller):
        asked_at.append((learner.replay_buffer.pos, candidate[0].copy(), bool(learner.certifier.persisting[0])))
        return act(learner, candidate, controller)

    monkeypatch.setattr(model.certifier, "act", recording)
    model.learn(700)
    buffer = model.replay_buffer
    stored = buffer.proposals[: buffer.pos, 0]
    assert stored.shape == (buffer.pos, 1) and np.isnan(stored[:300]).all()  # the warm-up: the controller acted
    for row, candidate, persisting in asked_at:
        if persisting:
            assert np.isnan(stored[row]).all()
        else:
            np.testing.assert_array_equal(stored[row], candidate)
    asked = ~np.isnan(stored).any(axis=1)
    refused = buffer.shield_refused[: buffer.pos, 0]
    assert (asked & refused).any() and (asked & ~refused).any() and (~asked[300:]).any()
    executed = buffer.actions[: buffer.pos, 0]
    np.testing.assert_array_equal(stored[asked & ~refused], executed[asked & ~refused])  # proposed = executed
    assert (stored[asked & refused] != executed[asked & refused]).any()

    batch = model._sample_batch(256)
    slots = batch.samples.indices.long().numpy()
    assert (asked & refused)[slots].any() and (~asked[slots]).any()
    expected = np.where(asked[slots, None], stored[slots], executed[slots])
    np.testing.assert_array_equal(batch.critic.actions[: batch.size].numpy(), expected)
    np.testing.assert_array_equal(batch.samples.actions.numpy(), executed[slots])  # the executed rows are kept

    every = np.arange(buffer.pos - 1)
    following = next_slots(buffer, every)
    handed, _ = model._executed_next(every)
    np.testing.assert_array_equal(handed, np.where(following >= 0, ~asked[np.maximum(following, 0)], refused[every]))
    executed_rule = refused[every] | np.where(following >= 0, refused[np.maximum(following, 0)], False)
    assert (handed != executed_rule).any()  # a refused proposal before the actor's turn: not a handover


def test_the_deployed_policy_is_the_shielded_system_and_travels_with_the_model(tmp_path):
    """``predict`` deploys what training executed: the actor's action where the certificate proves it at the state,
    else a step toward the controller's, else the controller's to the episode's end; the saved model carries the
    data its certificate reads, and predicts the same after loading; ``shielded=False`` is the actor alone."""
    from lipsafe.safe_lsdpg.shield import STEPS

    model = SafeLSDPG(
        "MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env", seed=0, **FAST
    ).learn(900)  # fmt: skip
    model.save(tmp_path / "deployed")
    model.save(tmp_path / "bare", exclude=["deployment_data"])
    loaded = SafeLSDPG.load(tmp_path / "deployed")
    bare = SafeLSDPG.load(tmp_path / "bare")
    assert loaded.replay_buffer.size_live() == 0 and loaded.deployment_buffer is loaded.deployment_data
    assert loaded.deployment_data.size_live() == 900 and bare.deployment_buffer is None
    buffer, certifier = model.replay_buffer, model.certifier
    env = gym.make("CliffEdge-v0")
    kinds, handed_over, state, loaded_state = [], False, None, None
    obs, _ = env.reset(seed=4)
    for t in range(100):
        start = np.array([t == 0])
        action, state = model.predict(obs, state=state, episode_start=start)
        again, loaded_state = loaded.predict(obs, state=loaded_state, episode_start=start)
        np.testing.assert_array_equal(action, again)
        np.testing.assert_allclose(bare.predict(obs)[0], cautious_edge_controller(obs[None])[0].clip(-1, 1), atol=1e-6)
        actor = model.policy.predict(obs, deterministic=True)[0]
        np.testing.assert_array_equal(model.predict(obs, shielded=False)[0], actor)
        controller = np.clip(cautious_edge_controller(obs[None])[0], -1, 1)
        steps = controller + np.asarray(STEPS)[:, None] * (actor - controller)
        proven = certifier.certified(buffer, obs[None].astype(np.float64), obs[None], steps[None].astype(np.float64))[0]
        chosen = int(np.flatnonzero(proven)[0]) if proven.any() and not handed_over else len(STEPS) - 1
        np.testing.assert_allclose(action, steps[chosen], atol=1e-6)
        kinds.append(chosen)
        handed_over |= not proven.any()
        assert bool(state[0, 0]) == handed_over  # the controller keeps control once nothing was proven
        obs, _, terminated, truncated, info = env.step(action)
        assert info["cost"] == 0
        if terminated or truncated:
            break
    assert min(kinds) < len(STEPS) - 1 and handed_over  # a step toward the actor was executed, then the controller
    fresh, _ = model.predict(obs, state=state, episode_start=np.array([True]))  # a new episode forgets the handover
    np.testing.assert_array_equal(fresh, model.predict(obs)[0])


def test_finer_shield_steps_execute_the_certified_frontier_along_the_segment(monkeypatch):
    """``shield.steps = N``: the candidates are ``k / N`` of the way from the controller's action to the actor's,
    and the largest certified one is executed; the default halvings stop at ½ where ¾ is certified too."""
    from lipsafe.safe_lsdpg.certificate import MarginShield
    from lipsafe.safe_lsdpg.margin import Certification
    from lipsafe.safe_lsdpg.shield import step_fractions

    assert step_fractions(4) == (1.0, 0.75, 0.5, 0.25, 0.0) and step_fractions(None) == STEPS
    buffer = _buffer()
    _add(buffer, np.array([0.0, 0.0]), np.array([0.0]))
    settings = MarginCertificate(1.0, (LIPSCHITZ_STATE, LIPSCHITZ_ACTION), 1.0)

    def up_to(limit):  # every candidate action up to `limit` is certified, nothing beyond
        def certify(buffer, states, query, candidates, constants, vec_env, backup=None):
            proven = th.as_tensor(np.where(candidates[..., 0] <= limit, 1.0, -1.0))
            return Certification(margin=proven, recovery=proven), np.zeros((len(states), 1), dtype=np.int64)

        return certify

    executed = {}
    for steps in (None, 8):
        shield = MarginShield(settings, np.ones(1), n_envs=1, fractions=step_fractions(steps))
        shield.persisting[:] = False
        monkeypatch.setattr(shield, "_certify", up_to(0.8))
        state = np.zeros((1, 2))
        executed[steps] = float(shield.decide(buffer, state, state, np.ones((1, 1)), np.zeros((1, 1)), 0)[0, 0])
    assert executed == {None: 0.5, 8: 0.75}
    with pytest.raises(ValueError, match="shield steps are the margin certificate's"):
        SafeLSDPG("MlpPolicy", "CliffEdge-v0", shield={"steps": 8})
    with pytest.raises(ValueError, match=r"shield.steps must be an integer >= 1"):
        SafeLSDPG("MlpPolicy", "CliffEdge-v0", initial_policy=cautious_edge_controller, certificate="env",
                  shield={"steps": 0})  # fmt: skip
