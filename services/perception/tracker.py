"""One subject's human-motion perception: gate -> velocity -> goals -> belief -> prediction.

This composes the pure pieces of thesis section 3.2.3 for one tracked wrist:

1. **Gate.** A sample is rejected (and counted) when a number is NaN/inf (``"nan"``), its
   stamp does not increase (``"stale"``), or it jumps farther than a wrist can move,
   :math:`\\|\\mathbf{o}_t - \\mathbf{o}_{last}\\| > v_{max} \\Delta t + \\delta_{noise}`
   (``"teleport"``). Rejected samples touch no state: not the velocity window, not the
   goal model, not the belief. A marker that really moved (it stays where it jumped to)
   is let through once the bound has grown with the gap; the velocity window then
   restarts, as after any gap longer than ``gap_reset_s``.
2. **Velocity / zero-velocity points** (:mod:`kobo.services.perception.zero_velocity`).
3. **Goal GMM** (eq. 3.9-3.11, :mod:`kobo.services.perception.goals`) on each new point.
4. **Goal history and transitions** (eq. 3.14-3.15, :mod:`kobo.services.perception.transitions`):
   the goal of each stop is the component that explains its point best; a stop at a goal
   other than the last one is a transition. On arrival the belief is reset to the
   transition row (the belief is then about the *next* goal). Belief prior and particles
   use :math:`(1 - \\eta) P + \\eta U` (``transition_floor`` :math:`\\eta`, ``U`` uniform
   over the other goals): a transition never seen has :math:`P = 0`, and a zero prior
   would lock the belief on a wrong goal for the whole reach.
5. **Belief** (eq. 3.12-3.13) every accepted moving frame, and **particles** on demand
   (:mod:`kobo.services.perception.belief`).

The learned part (GMM, transitions, reach speed, mean stay) round-trips through
:class:`PerceptionState` (msgpack, no pickle); :meth:`Perception.save` writes it atomically.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.errors import KoboError
from kobo.common.messages import NDArray
from kobo.common.persist import atomic_write_bytes
from kobo.services.perception.belief import belief_update, predict_particles
from kobo.services.perception.config import TrackerConfig
from kobo.services.perception.goals import GoalSnapshot, IncrementalGoalModel
from kobo.services.perception.transitions import TransitionModel
from kobo.services.perception.zero_velocity import VelocityEstimator, ZeroVelocityDetector

__all__ = [
    "Perception",
    "PerceptionState",
    "PerceptionStats",
    "Prediction",
    "StateError",
    "Update",
]

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]


class StateError(KoboError, ValueError):
    """A persisted perception state that cannot be loaded (one-line message)."""


class PerceptionState(msgspec.Struct, frozen=True, kw_only=True, tag="perception_state@1"):
    """Everything one subject has learned (raw GMM covariances, P without uniform fill)."""

    goal_ids: tuple[int, ...]
    next_goal_id: int
    means_m: NDArray  # (K, 3)
    covariances_m2: NDArray  # (K, 3, 3) unfloored
    supports: NDArray  # (K,)
    ages: NDArray  # (K,) int64
    transition_probabilities: NDArray  # (K, K)
    transition_counts: NDArray  # (K, K)
    reach_speed_m_s: float
    dwell_s: float
    last_goal: int = -1
    dwell_by_goal_s: dict[int, float] = msgspec.field(default_factory=dict)


@dataclass
class PerceptionStats:
    """Counters of one subject's stream."""

    accepted: int = 0
    rejected_nan: int = 0
    rejected_stale: int = 0
    rejected_teleport: int = 0
    zero_velocity_points: int = 0
    goals_created: int = 0
    goals_deleted: int = 0
    transitions: int = 0
    window_resets: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_nan + self.rejected_stale + self.rejected_teleport


@dataclass(frozen=True, slots=True, eq=False)
class Update:
    """Result of :meth:`Perception.update` for one sample.

    Attributes:
        stamp_s: the sample's time.
        accepted: False when the gate rejected the sample (then ``rejection`` says why and
            every other field repeats the last accepted state).
        rejection: ``""``, ``"nan"``, ``"stale"`` or ``"teleport"``.
        goal_ids: (K,) stable ids, in the order of ``probabilities``.
        probabilities: :math:`b_t`, shape (K,).
        most_likely: goal id with the highest belief, -1 when K = 0.
        position_m: filtered wrist position, shape (3,).
        velocity_m_s: smoothed velocity, shape (3,).
        at_goal: id of the goal the wrist rests at, -1 while moving.
        goals_changed: the goal GMM changed at this sample.
        zero_velocity_point_m: shape (3,) when a zero-velocity point was detected here.
    """

    stamp_s: float
    accepted: bool
    rejection: str
    goal_ids: tuple[int, ...]
    probabilities: Array
    most_likely: int
    position_m: Array
    velocity_m_s: Array
    at_goal: int
    goals_changed: bool
    zero_velocity_point_m: Array | None = None


class Prediction(NamedTuple):
    """``particles_m`` (M, S, 3) at absolute ``times_s`` (S,)."""

    particles_m: Array
    times_s: Array


@dataclass(slots=True)
class _Kinematics:
    stamp_s: float = -math.inf
    raw_m: Vec3 = (math.nan, math.nan, math.nan)
    position_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)
    speed_m_s: float = 0.0
    valid: bool = False


class Perception:
    """Goal tracker and belief tracker of one subject (see the module docstring).

    Not thread-safe: one caller at a time (the service serialises per subject).
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = cfg = config or TrackerConfig()
        self.rng = np.random.default_rng(cfg.seed)
        self.stats = PerceptionStats()
        self._velocity = VelocityEstimator(
            cfg.zero_velocity.window_s, cfg.zero_velocity.min_window_samples
        )
        self._stops = ZeroVelocityDetector(cfg.zero_velocity)
        self._gmm = IncrementalGoalModel(cfg.goals)
        self._transitions = TransitionModel(cfg.belief.transition_decay)
        self._kin = _Kinematics()
        self._goals_m = np.zeros((0, 3))
        self._ids: tuple[int, ...] = ()
        self._belief = np.zeros(0)
        self._tau = np.zeros(0)  # transition row of the last goal (belief prior)
        self._P = np.zeros((0, 0))
        self._P_eff = self._P  # P with the transition floor (belief prior, particles)
        self._last_goal = -1  # id
        self._at_goal = -1  # id while resting
        self._rest_elapsed_s = 0.0
        self._after_teleport = False
        self.reach_speed_m_s = cfg.prediction.reach_speed_m_s
        self.dwell_s = cfg.prediction.dwell_s  # mean stay over all goals (prior of new ones)
        self.dwell_by_goal_s: dict[int, float] = {}

    # --- views -----------------------------------------------------------------------------
    @property
    def goals(self) -> GoalSnapshot:
        return self._gmm.snapshot()

    @property
    def goal_ids(self) -> tuple[int, ...]:
        return self._ids

    @property
    def belief(self) -> Array:
        """:math:`b_t` (K,), a copy, ordered like :attr:`goal_ids`."""
        return self._belief.copy()

    @property
    def transition_matrix(self) -> Array:
        """``P`` (K, K) of eq. 3.14-3.15 over :attr:`goal_ids` (unseen rows uniform over the
        other goals; without the ``transition_floor`` used by belief and particles)."""
        return self._P.copy()

    @property
    def transitions(self) -> TransitionModel:
        return self._transitions

    @property
    def last_stamp_s(self) -> float:
        return self._kin.stamp_s

    # --- seeding ---------------------------------------------------------------------------
    def seed_goals(
        self,
        means_m: npt.ArrayLike,
        *,
        std_m: float = 0.02,
        transitions: npt.ArrayLike | None = None,
        pseudo_count: float = 10.0,
    ) -> tuple[int, ...]:
        """Known goals (K, 3) instead of learned ones; optional transition matrix (K, K).

        ``pseudo_count`` is how many observed transitions per row the seeded matrix is
        worth (eq. 3.14 counts). Returns the new goal ids.
        """
        self._gmm.seed(means_m, std_m=std_m)
        self._transitions = TransitionModel(self.config.belief.transition_decay)
        self._transitions.sync(self._gmm.ids)
        if transitions is not None:
            p = np.array(transitions, dtype=np.float64)
            self._transitions.restore(self._gmm.ids, p, p * pseudo_count)
        self._last_goal = -1
        self._at_goal = -1
        self._sync_goals(reset_belief=True)
        return self._ids

    # --- per sample ------------------------------------------------------------------------
    def update(self, stamp_s: float, position_m: Sequence[float] | Array) -> Update:
        """Gate, then advance every model with one wrist sample ``(3,)``.

        The per-frame path works on plain floats: at 3-D, numpy's per-call overhead would
        cost more than the arithmetic (the GMM, belief and particles are numpy).
        """
        try:
            x, y, z = (float(v) for v in position_m)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"position_m must be 3 numbers, got {position_m!r}") from exc
        stamp_s = float(stamp_s)
        kin = self._kin
        if not (
            math.isfinite(stamp_s) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
        ):
            self.stats.rejected_nan += 1
            return self._result(stamp_s, "nan")
        if stamp_s <= kin.stamp_s:
            self.stats.rejected_stale += 1
            return self._result(stamp_s, "stale")
        gap_s = stamp_s - kin.stamp_s
        gate = self.config.gate
        if math.isfinite(gap_s):
            rx, ry, rz = kin.raw_m
            jump2 = (x - rx) ** 2 + (y - ry) ** 2 + (z - rz) ** 2
            if jump2 > (gate.max_speed_m_s * gap_s + gate.jump_tolerance_m) ** 2:
                self.stats.rejected_teleport += 1
                self._after_teleport = True
                return self._result(stamp_s, "teleport")
            relocated = self._after_teleport and jump2 > gate.jump_tolerance_m**2
            self._after_teleport = False
            if gap_s > gate.gap_reset_s or relocated:
                # a gap, or a marker that stayed where it jumped to until the bound let it
                # through: the window would mix two places into one huge velocity
                self._velocity.reset()
                self._stops.reset()
                self.stats.window_resets += 1
        self.stats.accepted += 1
        raw = (x, y, z)
        estimate = self._velocity.push(stamp_s, x, y, z)
        prev_position = kin.position_m
        prev_valid = kin.valid
        kin.stamp_s, kin.raw_m = stamp_s, raw
        kin.position_m, kin.velocity_m_s = estimate.position_m, estimate.velocity_m_s
        kin.speed_m_s, kin.valid = estimate.speed_m_s, estimate.valid

        event = self._stops.step(stamp_s, raw, estimate)
        self._rest_elapsed_s = event.rest_elapsed_s
        changed = False
        if event.ended_stop_s is not None:
            rate = self.config.prediction.dwell_learning_rate
            self.dwell_s += rate * (event.ended_stop_s - self.dwell_s)
            if self._last_goal >= 0:  # the goal this stop was assigned to
                mean = self.dwell_by_goal_s.get(self._last_goal, self.dwell_s)
                self.dwell_by_goal_s[self._last_goal] = mean + rate * (event.ended_stop_s - mean)
        if event.point_m is not None:
            changed = self._on_zero_velocity(event.point_m)
        if not event.resting:
            self._at_goal = -1
        belief = self.config.belief
        if (
            estimate.valid
            and prev_valid
            and not event.resting
            and estimate.speed_m_s > belief.min_speed_m_s
        ):
            rate = self.config.prediction.speed_learning_rate
            self.reach_speed_m_s += rate * (estimate.speed_m_s - self.reach_speed_m_s)
            if self._ids:
                self._belief, _ = belief_update(
                    self._belief,
                    self._tau,
                    belief.prior_mix,
                    prev_position,
                    estimate.position_m,
                    estimate.speed_m_s,
                    gap_s,
                    self._goals_m,
                    belief.diffusion_m2_s,
                    belief.capture_radius_m,
                )
        return self._result(stamp_s, "", changed, event.point_m)

    def _on_zero_velocity(self, point_m: Array) -> bool:
        self.stats.zero_velocity_points += 1
        outcome = self._gmm.observe(point_m)
        self.stats.goals_created += int(outcome.created)
        self.stats.goals_deleted += len(outcome.deleted)
        self._transitions.sync(self._gmm.ids)
        if self._last_goal in outcome.deleted:
            self._last_goal = -1
        if self._last_goal >= 0 and self._last_goal != outcome.goal_id:
            self._transitions.observe(self._last_goal, outcome.goal_id)
            self.stats.transitions += 1
        self._last_goal = outcome.goal_id
        self._at_goal = outcome.goal_id
        self._sync_goals(reset_belief=True)
        return True

    def _sync_goals(self, *, reset_belief: bool) -> None:
        """Refresh cached arrays after the GMM or transitions changed."""
        old = dict(zip(self._ids, self._belief, strict=True))
        self._ids = self._gmm.ids
        self._goals_m = self._gmm.means_m
        self._transitions.sync(self._ids)
        self._P = self._transitions.matrix()
        self.dwell_by_goal_s = {g: d for g, d in self.dwell_by_goal_s.items() if g in self._ids}
        k = len(self._ids)
        if k == 0:
            self._belief = self._tau = np.zeros(0)
            self._P_eff = self._P
            return
        # An unobserved transition has P = 0 (eq. 3.14), and a zero prior could never be
        # revived by evidence: belief and particles use P blended with a uniform floor.
        floor = self.config.belief.transition_floor
        if k > 1 and floor > 0.0:
            uniform = (1.0 - np.eye(k)) / (k - 1)
            self._P_eff = (1.0 - floor) * self._P + floor * uniform
        else:
            self._P_eff = self._P
        if self._last_goal in self._ids:
            self._tau = self._P_eff[self._ids.index(self._last_goal)].copy()
        else:
            self._tau = np.full(k, 1.0 / k)
        if reset_belief:
            self._belief = self._tau.copy()
        else:
            b = np.array([old.get(goal, 1.0 / k) for goal in self._ids])
            self._belief = b / b.sum()

    def _result(
        self,
        stamp_s: float,
        rejection: str,
        changed: bool = False,
        point: Array | None = None,
    ) -> Update:
        kin = self._kin
        most = self._ids[int(self._belief.argmax())] if self._ids else -1
        return Update(
            stamp_s=stamp_s,
            accepted=not rejection,
            rejection=rejection,
            goal_ids=self._ids,
            probabilities=self._belief.copy(),
            most_likely=most,
            position_m=np.array(kin.position_m),
            velocity_m_s=np.array(kin.velocity_m_s),
            at_goal=self._at_goal,
            goals_changed=changed,
            zero_velocity_point_m=point,
        )

    # --- prediction ------------------------------------------------------------------------
    def predict(
        self,
        stamp_s: float | None = None,
        m_particles: int | None = None,
        s_steps: int | None = None,
        dt_s: float | None = None,
    ) -> Prediction:
        """M particles at times ``stamp_s + dt_s * (1..S)`` (defaults from the config).

        ``stamp_s`` defaults to the last accepted sample; particles start from the filtered
        position at that sample, so a later ``stamp_s`` rolls them forward first.
        """
        pc = self.config.prediction
        m = pc.particles if m_particles is None else m_particles
        s = pc.steps if s_steps is None else s_steps
        dt = pc.dt_s if dt_s is None else dt_s
        if m < 1 or s < 1 or not dt > 0.0:
            raise ValueError("need m_particles >= 1, s_steps >= 1 and dt_s > 0")
        kin = self._kin
        if not math.isfinite(kin.stamp_s):
            raise ValueError("no accepted wrist sample yet: nothing to predict from")
        t0 = kin.stamp_s if stamp_s is None else max(float(stamp_s), kin.stamp_s)
        times: Array = t0 + dt * np.arange(1, s + 1, dtype=np.float64)
        resting = self._ids.index(self._at_goal) if self._at_goal in self._ids else -1
        particles = predict_particles(
            self.rng,
            kin.position_m,
            kin.velocity_m_s,
            times,
            kin.stamp_s,
            self._goals_m,
            self._belief,
            self._P_eff,
            m,
            resting_at=resting,
            rest_elapsed_s=self._rest_elapsed_s,
            reach_speed_m_s=self.reach_speed_m_s,
            dwell_s=np.array([self.dwell_by_goal_s.get(g, self.dwell_s) for g in self._ids]),
            speed_spread=pc.speed_spread,
            position_noise_m=pc.position_noise_m,
        )
        return Prediction(particles, times)

    # --- persistence -----------------------------------------------------------------------
    def state(self) -> PerceptionState:
        ids, means, covs, supports, ages = self._gmm.raw_state()
        t_ids, p, n = self._transitions.raw_state()
        assert t_ids == ids
        return PerceptionState(
            goal_ids=ids,
            next_goal_id=self._gmm.next_id,
            means_m=NDArray.of(means.reshape(len(ids), 3)),
            covariances_m2=NDArray.of(covs.reshape(len(ids), 3, 3)),
            supports=NDArray.of(supports),
            ages=NDArray.of(ages, dtype=np.int64),
            transition_probabilities=NDArray.of(p.reshape(len(ids), len(ids))),
            transition_counts=NDArray.of(n.reshape(len(ids), len(ids))),
            reach_speed_m_s=self.reach_speed_m_s,
            dwell_s=self.dwell_s,
            last_goal=self._last_goal,
            dwell_by_goal_s={g: d for g, d in self.dwell_by_goal_s.items() if g in ids},
        )

    def restore(self, state: PerceptionState) -> None:
        """Take over a learned state (kinematics and belief start afresh)."""
        try:
            ids = tuple(state.goal_ids)
            self._gmm.restore(
                ids,
                state.means_m.to_numpy(),
                state.covariances_m2.to_numpy(),
                state.supports.to_numpy(),
                state.ages.to_numpy().astype(np.int64),
                state.next_goal_id,
            )
            self._transitions.restore(
                ids,
                state.transition_probabilities.to_numpy(),
                state.transition_counts.to_numpy(),
            )
        except ValueError as exc:
            raise StateError(f"perception state: {exc}") from exc
        if not (
            state.reach_speed_m_s > 0.0
            and state.dwell_s >= 0.0
            and all(d >= 0.0 for d in state.dwell_by_goal_s.values())
        ):
            raise StateError("perception state: reach speed and stays must be positive")
        self.reach_speed_m_s = state.reach_speed_m_s
        self.dwell_s = state.dwell_s
        self.dwell_by_goal_s = {g: d for g, d in state.dwell_by_goal_s.items() if g in ids}
        self._last_goal = state.last_goal if state.last_goal in ids else -1
        self._at_goal = -1
        self._sync_goals(reset_belief=True)

    def to_bytes(self) -> bytes:
        return msgspec.msgpack.encode(self.state())

    def save(self, path: Path | str) -> None:
        """Write the learned state atomically (tmp + fsync + rename)."""
        atomic_write_bytes(path, self.to_bytes())

    def load(self, path: Path | str) -> None:
        """Restore from :meth:`save`'s file; :class:`StateError` names the file on failure."""
        try:
            data = Path(path).read_bytes()
            state = msgspec.msgpack.decode(data, type=PerceptionState)
        except OSError as exc:
            raise StateError(f"{path}: cannot read perception state: {exc}") from exc
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise StateError(f"{path}: not a perception state: {exc}") from exc
        try:
            self.restore(state)
        except StateError as exc:
            raise StateError(f"{path}: {exc}") from exc
