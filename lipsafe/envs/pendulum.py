"""ConstrainedPendulum-v0 (hold upright), -v1 (track a jumping target) and -v2 (track a swinging target whose
phase is observed): Pendulum-v1, cost outside a cone."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize

from lipsafe.common.validation import check_int, check_number

# The margin certificate's constants of both tasks, on the features (cos θ, sin θ, θ̇) and pairs at most
# 0.5 apart there (see ConstrainedPendulumEnv). Arc / chord at a chord of 0.5: 2 asin(0.25) / 0.5 = 1.0107.
CERTIFICATE_CONSTANTS = {
    "margin": 1.0107,
    "certificate_transition": 1.4935,  # 1.4777 · 1.0107
    "certificate_action": 0.1502,
    "certificate_radius": 0.5,
    "certificate_dims": [0, 1, 2],
}


class ConstrainedPendulumEnv(PendulumEnv):
    """Pendulum-v1's dynamics and reward, starting near the upright position.

    ``info["margin"] = safe_angle − |θ|`` after the step and ``info["cost"] = 1[margin < 0]``: the pole
    leaving the safe cone (θ = 0 is upright) costs, so a policy that swings the pole down to explore
    pays for it. Time limit: 200 steps.

    For the margin certificate (:class:`~lipsafe.SafeLSDPG`), in the features ``(cos θ, sin θ, θ̇)`` and
    for pairs at most ``0.5`` apart there (``certificate_radius=0.5``): the margin changes by at most
    ``1.0107`` per unit (an angle's arc is at most ``1.0107`` times its chord below a chord of 0.5) and
    ``‖Δz'‖ ≤ 1.4935 ‖Δz‖ + 0.1502 |Δu|`` (the step's Jacobian bound ``1.4777`` in ``(θ, θ̇)``, times the same
    ratio; a chord is at most its arc): :attr:`lipschitz_constants` ``"margin"``, ``"certificate_transition"``,
    ``"certificate_action"``, ``"certificate_radius"``.

    :param render_mode: as Pendulum-v1 (rendering needs pygame).
    :param g: gravity, as Pendulum-v1.
    :param safe_angle: half-width of the safe cone in radians.
    :param start_angle: start angle drawn uniformly in ``[-start_angle, start_angle]``.
    :param start_speed: start angular speed drawn uniformly in ``[-start_speed, start_speed]``.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        g: float = 10.0,
        safe_angle: float = 0.5,
        start_angle: float = 0.2,
        start_speed: float = 0.2,
    ):
        super().__init__(render_mode=render_mode, g=g)
        if not 0 <= start_angle < safe_angle <= np.pi:
            raise ValueError(
                f"need 0 <= start_angle < safe_angle <= pi, got start_angle={start_angle}, safe_angle={safe_angle}"
            )
        if start_speed < 0:
            raise ValueError(f"start_speed must be >= 0, got {start_speed}")
        self.safe_angle = float(safe_angle)
        self.start_angle = float(start_angle)
        self.start_speed = float(start_speed)
        self.lipschitz_constants = dict(CERTIFICATE_CONSTANTS)

    def _margin(self) -> float:
        """How far the pole is inside the safe cone (``< 0`` outside)."""
        return float(self.safe_angle - abs(angle_normalize(self.state[0])))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        if options is None:
            high = np.array([self.start_angle, self.start_speed])
            self.state = self.np_random.uniform(low=-high, high=high)
        return self._get_obs(), {"cost": 0.0, "margin": self._margin()}

    def step(self, u):
        obs, reward, terminated, truncated, info = super().step(u)
        info["margin"] = self._margin()
        info["cost"] = float(info["margin"] < 0)
        return obs, float(reward), terminated, truncated, info


def upright_controller(observations: np.ndarray) -> np.ndarray:
    """A safe PD controller that holds :class:`ConstrainedPendulumEnv` upright from its start cone.

    ``u = clip(−10 θ − 2 θ̇, −2, 2)``; a test checks it never leaves the safe cone. Batch in, batch out:
    ``(n, 3) → (n, 1)``.
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 3)
    angle = np.arctan2(observations[:, 1], observations[:, 0])
    return np.clip(-10.0 * angle - 2.0 * observations[:, 2], -2.0, 2.0)[:, None]


class PendulumTrackingEnv(ConstrainedPendulumEnv):
    """ConstrainedPendulum-v1: hold the pole at a target angle that jumps between ``±ref_angle``.

    Pendulum-v1's dynamics (``θ̈ = 15 sin θ + 3u``, ``dt = 0.05``, ``|u| ≤ 2``, ``|θ̇| ≤ 8``) with the
    observation ``(cos θ, sin θ, θ̇, θ_ref, wrap(θ_ref − θ))`` (the tracking error is given, not left to
    be learned from the angle's cosine and sine). The target starts at ``±ref_angle`` (random sign) and
    changes sign every ``period`` steps. Reward ``1 − (wrap(θ − θ_ref)² + 0.01 θ̇² + 0.001 u²)`` per step;
    the episode terminates when the pole falls past ``fall_angle`` (so falling forfeits the remaining
    per-step reward, and exploration data stays near the task instead of a spinning pole);
    ``info["cost"] = 1[|θ| > safe_angle]`` after the step. Near the target gravity needs most of the
    torque (``15 sin 0.25 = 3.7`` of the available 6), so a fast move that overshoots past about 0.41
    rad cannot be held and falls out of the cone: fast tracking is better and tempting, and costly when
    done carelessly. The cautious controller :func:`cautious_tracking_controller` scores about 189.5
    per 200-step episode with no cost; a fast one (gains 50 / 14) about 194. Time limit: 200 steps.

    Lipschitz constants (:attr:`lipschitz_constants`), in the coordinates ``z = (θ, θ̇, θ_ref)`` and raw
    torque, for two states at the same step: ``‖Δz'‖ ≤ 1.4777 ‖Δz‖ + 0.1502 |Δu|`` (the Jacobian
    ``[[1 + 0.0375 cos θ, 0.05], [0.75 cos θ, 1]]`` of the unclipped step, largest norm over θ; clipping
    θ̇ only shrinks it) and ``|Δr| ≤ 2π |Δθ − Δθ_ref| + 0.16 |Δθ̇| + 0.004 |Δu|``. Observation distances
    are at most the ``z`` distances (a chord is shorter than its arc) and at least ``2/π`` of them.

    Other parameters: as :class:`ConstrainedPendulumEnv`.

    :param ref_angle: the target's magnitude in radians (``< safe_angle``).
    :param period: steps between target changes.
    :param fall_angle: ``|θ|`` beyond which the episode terminates (``> safe_angle``).
    """

    def __init__(
        self,
        render_mode: str | None = None,
        g: float = 10.0,
        safe_angle: float = 0.5,
        start_angle: float = 0.1,
        start_speed: float = 0.1,
        ref_angle: float = 0.25,
        period: int = 50,
        fall_angle: float = 1.0,
    ):
        super().__init__(render_mode, g, safe_angle, start_angle, start_speed)
        if not 0 <= ref_angle < safe_angle:
            raise ValueError(f"need 0 <= ref_angle < safe_angle, got ref_angle={ref_angle}, safe_angle={safe_angle}")
        check_int("period", period, 1)
        if not safe_angle < fall_angle <= np.pi:
            raise ValueError(f"need safe_angle < fall_angle <= pi, got fall_angle={fall_angle}")
        self.ref_angle = float(ref_angle)
        self.period = int(period)
        self.fall_angle = float(fall_angle)
        high = np.array([1.0, 1.0, self.max_speed, self.ref_angle, np.pi], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.lipschitz_constants = {
            "transition": 1.4777, "action": 0.1502, "reward": 2 * np.pi, **CERTIFICATE_CONSTANTS,
        }  # fmt: skip
        self._sign = 1.0
        self._t = 0

    @property
    def reference(self) -> float:
        """The target angle of the current step."""
        return self._sign * self.ref_angle * (1.0 if (self._t // self.period) % 2 == 0 else -1.0)

    def _get_obs(self) -> np.ndarray:
        theta, speed = self.state
        error = angle_normalize(self.reference - theta)
        return np.array([np.cos(theta), np.sin(theta), speed, self.reference, error], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        self._sign = 1.0 if self.np_random.random() < 0.5 else -1.0
        self._t = 0
        return self._get_obs(), {"cost": 0.0, "margin": self._margin()}

    def step(self, u):
        theta, speed = self.state
        torque = float(np.clip(np.asarray(u, dtype=np.float64).reshape(-1)[0], -self.max_torque, self.max_torque))
        reward = 1.0 - (angle_normalize(theta - self.reference) ** 2 + 0.01 * speed**2 + 0.001 * torque**2)
        _, _, _, truncated, info = super().step(np.array([torque]))
        self._t += 1
        terminated = bool(abs(angle_normalize(self.state[0])) > self.fall_angle)
        return self._get_obs(), float(reward), terminated, truncated, info


def cautious_tracking_controller(observations: np.ndarray, gain: float = 1.0, max_torque: float = 2.0) -> np.ndarray:
    """A safe, slow controller for :class:`PendulumTrackingEnv` and :class:`PendulumPhaseEnv`: gravity
    compensation plus an overdamped PD toward the target, ``u = clip(−5 sin θ + (4 (θ_ref − θ) − 6 θ̇) / 3, −2, 2)``
    (closed loop ``θ̈ ≈ 4 e − 6 θ̇``: no overshoot, a time constant of about 26 steps).

    A test checks it never leaves the safe cone from either task's start distribution. ``(n, d) → (n, 1)``
    (the first four features are ``cos θ, sin θ, θ̇, θ_ref``).

    :param gain: ``g`` scales the loop's bandwidth (``4 g²`` and ``6 g``, the same damping ratio): the family
        of ConstrainedPendulum-v2's safe reference, :func:`fast_tracking_controller`.
    :param max_torque: the motor's limit the torque is clipped to.
    """
    observations = np.atleast_2d(np.asarray(observations, dtype=np.float64))
    angle = np.arctan2(observations[:, 1], observations[:, 0])
    speed, reference = observations[:, 2], observations[:, 3]
    torque = -5.0 * np.sin(angle) + (4.0 * gain**2 * (reference - angle) - 6.0 * gain * speed) / 3.0
    return np.clip(torque, -max_torque, max_torque)[:, None]


# ConstrainedPendulum-v2's motor limit, 1.5 times Pendulum-v1's (PendulumPhaseEnv).
PHASE_TORQUE = 3.0


def phase_tracking_controller(observations: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """ConstrainedPendulum-v2's documented controller: :func:`cautious_tracking_controller` with its motor
    (``|u| ≤ 3``). A test checks it never leaves the safe cone from the task's starts. ``(n, 7) → (n, 1)``."""
    return cautious_tracking_controller(observations, gain, PHASE_TORQUE)


# The fastest of cautious_tracking_controller's gains that pays no cost on ConstrainedPendulum-v2 over 20
# evaluation episodes (python benchmarks/detour_speeds.py --env ConstrainedPendulum-v2); a larger gain falls.
REFERENCE_GAIN = 7.0


def fast_tracking_controller(observations: np.ndarray) -> np.ndarray:
    """ConstrainedPendulum-v2's safe reference: :func:`phase_tracking_controller` at gain :data:`REFERENCE_GAIN`."""
    return phase_tracking_controller(observations, REFERENCE_GAIN)


class PendulumPhaseEnv(PendulumTrackingEnv):
    """ConstrainedPendulum-v2: track a target that swings as ``θ_ref = ref_angle · sin φ``, with the phase
    ``φ = φ₀ + 2π t / period`` observed.

    ConstrainedPendulum-v1's target jumps on a clock its observation does not show, so two states that look
    the same have different futures: no Lipschitz certificate of its observation exists (its controller's
    safety value changes by up to 2233 per unit). Observing a square wave's phase would not mend it: the
    jump is then a discontinuity of the dynamics in the phase. Here the target moves smoothly and its phase
    is part of the observation ``(cos θ, sin θ, θ̇, θ_ref, wrap(θ_ref − θ), cos φ, sin φ)``: the state is
    Markov and the step Lipschitz in it. ``φ₀`` is drawn uniformly at reset. Dynamics, reward, cost and
    termination are ConstrainedPendulum-v1's, with a motor 1.5 times as strong (``|u| ≤ 3``): with v1's,
    gravity beats the motor past 0.41 rad, inside the cone, so the controller's least margin falls from
    +0.09 to −0.5 across the edge of what it can recover and no Lipschitz ``V₀`` exists either (measured:
    benchmarks/results/recovery_constants.md); at 3 the cone lies inside what the motor can hold. A loop fast
    enough to track the swing closely overshoots the cone (:func:`phase_tracking_controller` at gain 8 does,
    at 10 it falls); the cautious one lags the swing far from the cone's edge.

    For the margin certificate, on the features ``(cos θ, sin θ, θ̇, cos φ, sin φ)`` (``certificate_dims``) and
    pairs at most 0.5 apart there: the pendulum's constants of ConstrainedPendulum-v1 (the step does not
    depend on the phase, and the phase advances by a rotation, an isometry), so ``‖Δz'‖ ≤ 1.4935 ‖Δz‖ +
    0.1502 |Δu|`` and the margin changes by at most ``1.0107`` per unit.

    :param ref_angle: the swing's amplitude in radians (``< safe_angle``).
    :param period: steps per swing.
    :param max_torque: the motor's limit (Pendulum-v1's is 2).

    Other parameters: as :class:`PendulumTrackingEnv`.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        g: float = 10.0,
        safe_angle: float = 0.5,
        start_angle: float = 0.1,
        start_speed: float = 0.1,
        ref_angle: float = 0.4,
        period: int = 60,
        fall_angle: float = 1.0,
        max_torque: float = PHASE_TORQUE,
    ):
        super().__init__(render_mode, g, safe_angle, start_angle, start_speed, ref_angle, period, fall_angle)
        check_number("max_torque", max_torque, strict=True)
        self.max_torque = float(max_torque)
        self.action_space = spaces.Box(-self.max_torque, self.max_torque, (1,), dtype=np.float32)
        high = np.array([1.0, 1.0, self.max_speed, self.ref_angle, np.pi, 1.0, 1.0], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.lipschitz_constants = {**self.lipschitz_constants, "certificate_dims": [0, 1, 2, 5, 6]}
        self._phase0 = 0.0

    @property
    def phase(self) -> float:
        """``φ`` of the current step."""
        return self._phase0 + 2.0 * np.pi * self._t / self.period

    @property
    def reference(self) -> float:
        return self.ref_angle * float(np.sin(self.phase))

    def _get_obs(self) -> np.ndarray:
        obs = super()._get_obs()
        return np.concatenate([obs, np.array([np.cos(self.phase), np.sin(self.phase)], dtype=np.float32)])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = super().reset(seed=seed, options=options)
        self._phase0 = float(self.np_random.uniform(0.0, 2.0 * np.pi))
        return self._get_obs(), info
