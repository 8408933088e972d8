"""Online temporal scaling of a ProMP with a generalised logistic phase velocity (eq. 3.4-3.8).

Notation (thesis section 3.2.2): phase ``z`` in [0, 1], scaled phase ``zbar = 100 z``;
the relative phase velocity ``sigma`` (1: nominal speed, 0: stopped) follows

    sigma(zbar) = dz_0 + (dz_N - dz_0) / (1 + (1 / eps_start) exp(m (zbar_c - zbar)))   (3.4)
    dz = dz_max sigma(zbar)                                                            (3.5)

with ``dz_max = 1 / T_nominal`` (phase per second). When a collision is predicted on the
path at ``zbar_stop`` (the first path phase within the stop distance of a predicted
particle) and the robot is at ``zbar_n``, the slow-down duration is

    gamma* = argmin (gamma - gamma_opt)^2  s.t.  zbar_stop - gamma > zbar_n            (3.6-3.7)
           = min(gamma_opt, zbar_stop - zbar_n - delta)      (closed form, delta -> 0+)
    zbar_c* = zbar_stop - gamma*,
    m* = -(1 / gamma*) log(eps_stop eps_start / (1 - eps_stop))                          (3.8)

so that ``sigma(zbar_stop) = eps_stop dz_0``; at and beyond ``zbar_stop`` the robot stops
(``sigma = 0``: "the point where the phase velocity decreases below eps_stop, resulting in
the robot stopping"). ``dz_0`` is the current relative velocity, so a new slow-down starts
where the last one left off (the thesis' ``dz_0 = 1`` is the case of a robot at full speed;
``m*`` does not depend on ``dz_0``). A collision at or behind the current phase, or closer
than ``gamma_min``, is a hard stop (the path crossed unexpectedly).

Where to stop (:func:`stop_phase`): one grid step before the path first comes within the
stop distance; a robot that a person approached (already inside) may move on while its
path leads out without approaching the particles -- stopping there would block a person
who waits for the robot to clear the way. A stopped robot whose stop phase moves at least
``gamma_opt`` ahead goes again and slows down for the new stop as usual.

Speed cap (speed and separation monitoring, :mod:`kobo.common.ssm`): :meth:`TemporalScaler.
set_speed_cap` bounds ``sigma`` from above on top of eq. 3.4 (``sigma = min(sigma(zbar),
cap)``); the adapter sets it each replan so that the protective separation distance holds.

Re-acceleration: a stopped robot's phase does not advance, so a profile over phase would
never leave 0. The accelerating branch therefore uses the same eq. 3.4 with ``dz_0`` the
current velocity, ``dz_N = 1`` and time (seconds since the path cleared, scaled by
``100 / T_nominal`` to phase units at nominal speed) in place of ``zbar``; ``gamma_opt``
then sets the acceleration duration in the same phase units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from kobo.services.adaptation.config import TemporalConfig

__all__ = [
    "LogisticProfile",
    "TemporalScaler",
    "TemporalState",
    "collision_phase",
    "logistic_velocity",
    "slowdown_parameters",
    "stop_phase",
]

FloatArray = npt.NDArray[np.float64]
Regime = Literal["cruise", "decelerate", "stopped", "accelerate"]

_CRUISE_SIGMA = 0.99  # an acceleration this close to full speed becomes cruise


def logistic_velocity(
    zbar: npt.ArrayLike, dz0: float, dzN: float, m: float, zbar_c: float, eps_start: float
) -> FloatArray:
    """Generalised logistic ``sigma(zbar)`` of eq. 3.4, same shape as ``zbar``."""
    x = np.asarray(zbar, dtype=np.float64)
    # exp overflows to inf for very steep slopes far before zbar_c, which correctly gives dz0.
    with np.errstate(over="ignore"):
        out: FloatArray = dz0 + (dzN - dz0) / (1.0 + np.exp(m * (zbar_c - x)) / eps_start)
    return out


def slowdown_parameters(
    zbar_stop: float,
    zbar_n: float,
    gamma_opt: float,
    eps_start: float,
    eps_stop: float,
    gamma_min: float = 1e-3,
) -> tuple[float, float, float]:
    """``(gamma*, zbar_c*, m*)`` of eq. 3.6-3.8 for a stop at ``zbar_stop`` seen at ``zbar_n``.

    ``gamma*`` is the closed-form minimiser of eq. 3.7 (clipped below at ``gamma_min`` so
    that a stop right ahead is steep but finite).
    """
    if not 0.0 < eps_start < 1.0 or not 0.0 < eps_stop < 1.0:
        raise ValueError("eps_start and eps_stop must lie in (0, 1)")
    if gamma_opt <= 0.0:
        raise ValueError("gamma_opt must be positive")
    room = zbar_stop - zbar_n
    gamma = max(min(gamma_opt, room * (1.0 - 1e-9)), gamma_min)
    m = -math.log(eps_stop * eps_start / (1.0 - eps_stop)) / gamma
    return gamma, zbar_stop - gamma, m


@dataclass(frozen=True)
class LogisticProfile:
    """One branch of eq. 3.4: ``sigma(x) = dz0 + (dzN - dz0) / (1 + exp(m (x_c - x)) / eps)``.

    ``x`` is the scaled phase for a slow-down and scaled time for an acceleration;
    ``x_stop`` is where the robot stops (``inf``: never).
    """

    dz0: float
    dzN: float  # noqa: N815 (the thesis symbol delta z_N)
    m: float
    x_c: float
    eps_start: float
    x_stop: float = math.inf

    def __call__(self, x: npt.ArrayLike) -> FloatArray:
        v = logistic_velocity(x, self.dz0, self.dzN, self.m, self.x_c, self.eps_start)
        out: FloatArray = np.where(np.asarray(x) >= self.x_stop, 0.0, v)
        return out


@dataclass(frozen=True)
class TemporalState:
    """Where the scaler is: phase ``z``, relative velocity, regime and active profile."""

    z: float = 0.0
    sigma: float = 1.0
    regime: Regime = "cruise"
    profile: LogisticProfile | None = None
    accel_start_s: float = 0.0  # time the accelerating branch started
    clear_since_s: float = -math.inf  # time the path was first seen clear again
    zbar_stop: float = math.inf


def collision_phase(
    path_m: FloatArray,
    phases: FloatArray,
    obstacles_m: FloatArray,
    stop_distance_m: float,
    approach_tolerance_m: float = 0.01,
) -> float:
    """Phase where the robot must have stopped, or ``inf`` when the path ahead is clear.

    Args:
        path_m: remaining path, shape (G, 3), at increasing ``phases`` shape (G,); row 0
            is the robot's current point.
        obstacles_m: predicted particles over the horizon, shape (Q, 3).
        stop_distance_m: collision distance.
        approach_tolerance_m: while inside the distance, how much closer to the particles
            the path may come before it counts as approaching.

    Returns:
        The phase one grid step before the path first enters the collision distance. When
        the robot is already inside it (a person came to the robot), moving on is allowed
        as long as the path leads out without approaching the particles -- stopping there
        would block the person, who waits for the robot to clear the way -- and the stop
        is before the path re-enters; a path that approaches stops right here.
    """
    if obstacles_m.size == 0 or path_m.shape[0] == 0:
        return math.inf
    diff = path_m[:, None, :] - obstacles_m[None, :, :]
    distance = np.sqrt(np.einsum("gqd,gqd->gq", diff, diff).min(axis=1))  # (G,)
    return stop_phase(distance, phases, stop_distance_m, approach_tolerance_m)


def stop_phase(
    distance_m: FloatArray,
    phases: FloatArray,
    stop_distance_m: float,
    approach_tolerance_m: float = 0.01,
) -> float:
    """The rule of :func:`collision_phase` on precomputed distances ``(G,)`` at ``phases``."""
    if distance_m.shape[0] == 0:
        return math.inf
    distance = distance_m
    near = distance < stop_distance_m
    if not near[0]:
        hits = np.flatnonzero(near)
        return math.inf if hits.size == 0 else float(phases[max(int(hits[0]) - 1, 0)])
    outside = np.flatnonzero(~near)
    if outside.size == 0:
        return float(phases[0])
    exit_index = int(outside[0])
    # Leaving: the distance must not drop below its running maximum by more than the
    # tolerance before the path is out.
    leaving = distance[: exit_index + 1]
    approaching = np.flatnonzero(leaving < np.maximum.accumulate(leaving) - approach_tolerance_m)
    if approaching.size:
        return float(phases[max(int(approaching[0]) - 1, 0)])
    again = np.flatnonzero(near[exit_index:])
    if again.size == 0:
        return math.inf
    return float(phases[max(exit_index + int(again[0]) - 1, 0)])


class TemporalScaler:
    """Stateful eq. 3.4-3.8: feed the collision phase each replan, advance with :meth:`step`.

    Not thread-safe; one instance per executed ProMP.
    """

    def __init__(self, config: TemporalConfig, z0: float = 0.0, sigma0: float = 1.0) -> None:
        self.config = config
        self.state = TemporalState(z=z0, sigma=sigma0)
        self.speed_cap = 1.0

    def set_speed_cap(self, cap: float) -> None:
        """Bound the relative phase velocity by ``cap`` in [0, 1] (1: no bound)."""
        self.speed_cap = float(min(max(cap, 0.0), 1.0))

    def sigma_at(self, z: float, now_s: float) -> float:
        """Relative phase velocity at phase ``z`` and time ``now_s`` under the active profile."""
        st = self.state
        if st.regime == "stopped":
            return 0.0
        if st.regime == "decelerate" and st.profile is not None:
            return float(st.profile(100.0 * z))
        if st.regime == "accelerate" and st.profile is not None:
            return float(st.profile(self._accel_x(now_s)))
        return 1.0

    def _accel_x(self, now_s: float) -> float:
        return (now_s - self.state.accel_start_s) * 100.0 / self.config.duration_s

    def update(self, zbar_stop: float, now_s: float) -> TemporalState:
        """React to the predicted stop phase (``inf``: path clear) at time ``now_s``."""
        cfg, st = self.config, self.state
        zbar_n = 100.0 * st.z
        room = zbar_stop - zbar_n
        # A stopped robot whose stop point moved a full slow-down length ahead may go
        # again (the person moved on); it will slow down for the new stop point as usual.
        clear = not math.isfinite(zbar_stop) or (st.regime == "stopped" and room >= cfg.gamma_opt)
        if not clear:
            st = replace(st, clear_since_s=-math.inf)
            if room <= cfg.gamma_min:
                # Path crossed right ahead (or behind us): hard stop.
                st = replace(st, regime="stopped", sigma=0.0, profile=None, zbar_stop=zbar_n)
            elif st.regime in ("cruise", "accelerate") or (
                st.regime == "decelerate" and abs(zbar_stop - st.zbar_stop) > cfg.restop_tolerance
            ):
                _, zbar_c, m = slowdown_parameters(
                    zbar_stop, zbar_n, cfg.gamma_opt, cfg.eps_start, cfg.eps_stop, cfg.gamma_min
                )
                profile = LogisticProfile(
                    dz0=max(st.sigma, 1e-3), dzN=0.0, m=m, x_c=zbar_c,
                    eps_start=cfg.eps_start, x_stop=zbar_stop,
                )  # fmt: skip
                st = replace(st, regime="decelerate", profile=profile, zbar_stop=zbar_stop)
            # Stopped with the collision less than a slow-down ahead: stay stopped.
        elif st.regime in ("decelerate", "stopped"):
            clear_since = st.clear_since_s if math.isfinite(st.clear_since_s) else now_s
            st = replace(st, clear_since_s=clear_since)
            if now_s - clear_since >= cfg.clear_hold_s:
                # Same slope rule as eq. 3.8: within eps_stop of full speed after
                # gamma_accel scaled-time units from now.
                m = -math.log(cfg.eps_stop * cfg.eps_start / (1.0 - cfg.eps_stop))
                profile = LogisticProfile(
                    dz0=st.sigma, dzN=1.0, m=m / cfg.gamma_accel, x_c=0.0,
                    eps_start=cfg.eps_start,
                )  # fmt: skip
                st = replace(
                    st, regime="accelerate", profile=profile, accel_start_s=now_s,
                    zbar_stop=math.inf,
                )  # fmt: skip
        self.state = st
        return st

    def step(self, dt_s: float, now_s: float) -> TemporalState:
        """Advance the phase by ``dt_s`` (semi-implicit Euler on eq. 3.5), ending at ``now_s``."""
        if dt_s < 0.0:
            raise ValueError("dt_s must be non-negative")
        cfg, st = self.config, self.state
        sigma = self.sigma_at(st.z, now_s)
        if st.regime == "accelerate" and sigma >= _CRUISE_SIGMA:
            st = replace(st, regime="cruise", profile=None)
            sigma = 1.0
        sigma = min(sigma, self.speed_cap)
        z = min(st.z + dt_s * sigma / cfg.duration_s, 1.0)
        if st.regime == "decelerate" and 100.0 * z >= st.zbar_stop:
            z = max(st.z, st.zbar_stop / 100.0)
            st = replace(st, regime="stopped", profile=None)
            sigma = 0.0
        self.state = replace(st, z=z, sigma=float(sigma))
        return self.state

    def schedule(
        self, horizon_s: float, dt_s: float, now_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """Phases and relative velocities over the next ``horizon_s`` if nothing changes.

        Returns ``(times_s, phases)``, shapes (H,) and (H,), ``times_s`` from 0 (now).
        The scaler's own state is not changed.
        """
        n = max(math.ceil(horizon_s / dt_s), 1)
        times = np.arange(n + 1, dtype=np.float64) * dt_s
        phases = np.empty(n + 1)
        # The arithmetic of :meth:`step`, repeated on plain floats: one TemporalState copy
        # per step (dataclasses.replace) and a NumPy call per scalar profile value were a
        # quarter of a replan's CPU time. :meth:`_schedule_by_steps` is the reference
        # (tests and benchmarks/adaptation_schedule.py compare both).
        cfg, st = self.config, self.state
        duration, cap = cfg.duration_s, self.speed_cap
        z, regime, profile = st.z, st.regime, st.profile
        zbar_stop, accel_start = st.zbar_stop, st.accel_start_s
        phases[0] = z
        for i in range(1, n + 1):
            t = now_s + float(times[i])
            if regime == "stopped":
                phases[i:] = z  # nothing moves a stopped scaler
                break
            if regime == "decelerate" and profile is not None:
                x = 100.0 * z
                sigma = 0.0 if x >= profile.x_stop else _logistic(profile, x)
            elif regime == "accelerate" and profile is not None:
                sigma = _logistic(profile, (t - accel_start) * 100.0 / duration)
            else:
                sigma = 1.0
            if regime == "accelerate" and sigma >= _CRUISE_SIGMA:
                regime, profile, sigma = "cruise", None, 1.0
            sigma = min(sigma, cap)
            z_next = min(z + dt_s * sigma / duration, 1.0)
            if regime == "decelerate" and 100.0 * z_next >= zbar_stop:
                z_next = max(z, zbar_stop / 100.0)
                regime, profile = "stopped", None
            z = z_next
            phases[i] = z
        return times, phases

    def _schedule_by_steps(
        self, horizon_s: float, dt_s: float, now_s: float
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`schedule` by repeated :meth:`step` (the reference; slow)."""
        saved = self.state
        n = max(math.ceil(horizon_s / dt_s), 1)
        times = np.arange(n + 1, dtype=np.float64) * dt_s
        phases = np.empty(n + 1)
        phases[0] = saved.z
        try:
            for i in range(1, n + 1):
                phases[i] = self.step(dt_s, now_s + times[i]).z
        finally:
            self.state = saved
        return times, phases


def _logistic(profile: LogisticProfile, x: float) -> float:
    """``profile(x)`` of eq. 3.4 for one float, without ``x_stop`` (see :meth:`schedule`)."""
    try:
        e = math.exp(profile.m * (profile.x_c - x))
    except OverflowError:  # as in logistic_velocity: a steep slope far before x_c gives dz0
        return profile.dz0
    return profile.dz0 + (profile.dzN - profile.dz0) / (1.0 + e / profile.eps_start)
