"""Online adaptation of one executed task-space ProMP to predicted people (thesis 3.2.1-3.2.2).

One :class:`Adapter` follows one motion (a :class:`~.promp_task.TaskProMP`) from phase 0
to 1. Each :meth:`Adapter.replan` advances the phase ``z`` to the current time (eq. 3.5),
turns the newest human predictions (``M`` particles x ``S`` steps, eq. 3.14-3.15) into the
obstacles ``O_t`` of the horizon segments, and adapts according to the mode:

``none``
    the ProMP mean at nominal speed (the thesis' mode N).
``spatial``
    deform the weights (eq. 3.1-3.3, :mod:`.spatial`); when infeasible, stop (hard stop of
    the temporal scaler) and re-accelerate once a deformation is feasible again (mode D).
``temporal``
    keep the path, scale the phase velocity (eq. 3.4-3.8, :mod:`.temporal`) (mode T).
``combined``
    deform; when infeasible, scale time along the last feasible path (thesis future work).

Horizon: prediction step ``s`` at time ``tau_s`` after now (``tau_1 < ... < tau_S``) is
matched with the robot's planned point at ``tau_s``; segment ``s`` joins the planned points
at ``tau_{s-1}`` and ``tau_s`` (``tau_0 = 0``, the robot now) and must keep ``eps_o`` from
the particles of step ``s`` (``O_t`` of eq. 3.1). Temporal scaling looks for the first
horizon step at which the robot, going on at full speed, would be within ``stop_distance_m``
of a particle of the steps around that time (:func:`timed_distances`), and stops one step
before it (:func:`~.temporal.stop_phase`). Both ignore the horizon ``goal_hold_s`` after the
motion reaches its goal (the robot leaves then) and particles without support
(:func:`supported_particles`); a person closer than ``eps_o`` already only forbids getting
closer still.

The output :class:`AdaptedPlan` samples the rest of the motion every ``plan_dt_s`` up to
``plan_horizon_s`` (times relative to now, shape (T,), positions shape (T, 3)).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.blas import one_blas_thread
from kobo.common.messages import ADAPTATION_MODES, AdaptationMode
from kobo.common.promp.task import TaskProMP
from kobo.services.adaptation.config import AdapterConfig
from kobo.services.adaptation.geometry import segment_distances
from kobo.services.adaptation.spatial import DeformationProblem, deform
from kobo.services.adaptation.temporal import TemporalScaler, stop_phase

__all__ = [
    "AdaptedPlan",
    "Adapter",
    "Prediction",
    "merge_predictions",
    "supported_particles",
    "timed_distances",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Predicted particles of one person: ``times_s`` (S,) absolute, ``particles_m`` (M, S, 3)."""

    times_s: FloatArray
    particles_m: FloatArray

    def __post_init__(self) -> None:
        t, p = self.times_s, self.particles_m
        if t.ndim != 1 or p.ndim != 3 or p.shape[1] != t.shape[0] or p.shape[2] != 3:
            raise ValueError(f"prediction shapes disagree: times {t.shape}, particles {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("prediction has non-finite values")


_FAR_M = 1e3  # where discarded particles are parked (no constraint is ever active there)


def supported_particles(
    obstacles_m: FloatArray, radius_m: float, min_fraction: float
) -> FloatArray:
    """Particles backed by at least ``min_fraction`` of their step's particles, (S, P, 3).

    M particles are a sample of where the person may be; the thesis constrains every one.
    A handful of particles that sampled an unlikely next goal then block the robot for
    good (a goal the person visits once a cycle is "predicted" in almost every horizon).
    A particle is kept when at least ``min_fraction`` of the particles of its step lie
    within ``radius_m`` of it (itself included) -- a density (chance-constraint) filter;
    the person's current surroundings, where all particles start, are always kept.
    Discarded particles are replaced by a kept one of the same step (the minimum over the
    step is unchanged), or parked far away when a step keeps none. Shape is preserved.
    """
    if min_fraction <= 0.0 or obstacles_m.shape[1] == 0:
        return obstacles_m
    S, P, _ = obstacles_m.shape
    diff = obstacles_m[:, :, None, :] - obstacles_m[:, None, :, :]  # (S, P, P, 3)
    close = np.einsum("sijd,sijd->sij", diff, diff) <= radius_m**2
    keep = close.sum(axis=2) >= max(int(np.ceil(min_fraction * P)), 1)  # (S, P)
    if np.all(keep):
        return obstacles_m
    out = np.array(obstacles_m, dtype=np.float64)
    for step in range(S):
        kept = np.flatnonzero(keep[step])
        if kept.size == 0:
            out[step] = _FAR_M
        else:
            out[step, ~keep[step]] = out[step, kept[0]]
    return out


def timed_distances(path_m: FloatArray, obstacles_m: FloatArray, window_steps: int) -> FloatArray:
    """Distance of each planned point to the particles of the steps around its time.

    Args:
        path_m: the robot at ``[now, tau_1, ..., tau_S]``, shape (S + 1, 3).
        obstacles_m: particles per step, shape (S, P, 3).
        window_steps: particles of steps ``s - w .. s + w`` count for point ``s`` (timing
            of the prediction is uncertain); point 0 (now) uses steps ``1 .. 1 + w``.

    Returns:
        Minimum distances, shape (S + 1,).
    """
    S = obstacles_m.shape[0]
    diff = path_m[:, None, None, :] - obstacles_m[None, :, :, :]  # (S + 1, S, P, 3)
    d = np.sqrt(np.einsum("tspd,tspd->tsp", diff, diff)).min(axis=2)  # (S + 1, S)
    point = np.arange(S + 1)[:, None]
    step = np.arange(1, S + 1)[None, :]
    near_in_time = np.abs(step - np.maximum(point, 1)) <= window_steps
    out: FloatArray = np.where(near_in_time, d, np.inf).min(axis=1)
    return out


def merge_predictions(
    predictions: Sequence[Prediction], now_s: float
) -> tuple[FloatArray, FloatArray] | None:
    """Future steps of all people on one time grid.

    The grid is the future steps (``tau_s > 0``) of the prediction with the most of them;
    every other person contributes, per grid step, its step nearest in time.

    Returns:
        ``(tau_s (S,), obstacles_m (S, P, 3))`` with ``P`` the total particle count, or
        ``None`` when no prediction reaches into the future.
    """
    future = [(p, p.times_s - now_s) for p in predictions]
    future = [(p, tau) for p, tau in future if np.any(tau > 0.0)]
    if not future:
        return None
    _ref, ref_tau = max(future, key=lambda item: int(np.sum(item[1] > 0.0)))
    keep = ref_tau > 0.0
    tau = ref_tau[keep]
    blocks = []
    for p, p_tau in future:
        idx = np.abs(p_tau[None, :] - tau[:, None]).argmin(axis=1)  # (S,)
        blocks.append(np.transpose(p.particles_m[:, idx, :], (1, 0, 2)))  # (S, M, 3)
    return tau, np.concatenate(blocks, axis=1)


@dataclass(frozen=True)
class AdaptedPlan:
    """One replan's output.

    Attributes:
        times_s: sample times relative to the replan time, shape (T,), from 0.
        positions_m: planned end-effector positions, shape (T, 3).
        phase: current phase ``z``.
        phase_velocity: current relative phase velocity ``sigma`` (eq. 3.4-3.5).
        min_predicted_distance_m: minimum distance of the plan to the time-matched particles
            over the horizon (``inf`` without predictions).
        solve_time_ms: wall time of the replan.
        feasible: the deformation (spatial / combined) was feasible.
        fallback: ``""``, ``"stop"`` or ``"temporal"``.
        done: the motion reached phase 1.
    """

    times_s: FloatArray
    positions_m: FloatArray
    phase: float
    phase_velocity: float
    min_predicted_distance_m: float
    solve_time_ms: float
    feasible: bool = True
    fallback: str = ""
    done: bool = False


class Adapter:
    """Follows and adapts one ProMP; see the module docstring. Not thread-safe."""

    def __init__(
        self,
        promp: TaskProMP,
        config: AdapterConfig,
        mode: AdaptationMode,
        start_s: float,
        problem_sink: Callable[[DeformationProblem], None] | None = None,
    ) -> None:
        """``problem_sink`` receives every eq. 3.1 problem solved (benchmarks record them)."""
        if mode not in ADAPTATION_MODES:
            raise ValueError(
                f"unknown adaptation mode {mode!r}; expected one of {ADAPTATION_MODES}"
            )
        self.promp = promp
        self.config = config
        self._problem_sink = problem_sink
        self.mode: AdaptationMode = mode
        self.w = np.array(promp.mean_w, dtype=np.float64)
        temporal = msgspec.structs.replace(config.temporal, duration_s=promp.duration_s)
        self.scaler = TemporalScaler(temporal)
        self._last_s = start_s
        g = np.linspace(0.0, 1.0, config.grid_points)
        self._grid = g
        self._Phi_grid_full = promp.basis(g)

    @property
    def phase(self) -> float:
        return self.scaler.state.z

    @property
    def done(self) -> bool:
        return self.scaler.state.z >= 1.0 - 1e-9

    def set_mode(self, mode: AdaptationMode) -> None:
        if mode not in ADAPTATION_MODES:
            raise ValueError(
                f"unknown adaptation mode {mode!r}; expected one of {ADAPTATION_MODES}"
            )
        self.mode = mode

    def current_position(self) -> FloatArray:
        """Planned end-effector position at the current phase, shape (3,)."""
        out: FloatArray = self.promp.positions([self.phase], self.w)[0]
        return out

    # --- one replan --------------------------------------------------------------------
    def replan(self, now_s: float, predictions: Sequence[Prediction] = ()) -> AdaptedPlan:
        """Advance to ``now_s`` and adapt to ``predictions`` (see the module docstring)."""
        started = time.perf_counter()
        with one_blas_thread():  # threadpool_limits(1) cost more than the replan
            dt = max(now_s - self._last_s, 0.0)
            self._last_s = now_s
            self.scaler.step(dt, now_s)
            merged = merge_predictions(predictions, now_s)
            if merged is not None:
                merged = (
                    merged[0],
                    supported_particles(
                        merged[1], self.config.support_radius_m, self.config.min_support_fraction
                    ),
                )
            feasible, fallback = True, ""
            if self.mode == "none" or self.done:
                pass
            elif self.mode == "temporal":
                self._temporal(merged, now_s)
            elif merged is None:
                self._relax_to_mean()
                self.scaler.update(math.inf, now_s)
            else:
                feasible = self._spatial(merged, now_s)
                if feasible:
                    self.scaler.update(math.inf, now_s)
                elif self.mode == "combined":
                    fallback = "temporal"
                    self._temporal(merged, now_s)
                else:
                    fallback = "stop"
                    self.scaler.update(100.0 * self.phase, now_s)  # hard stop here
            times, phases = self.scaler.schedule(
                self.config.plan_horizon_s, self.config.plan_dt_s, now_s
            )
            positions = self.promp.positions(phases, self.w)
            distance = self._predicted_distance(merged, now_s)
        return AdaptedPlan(
            times_s=times,
            positions_m=positions,
            phase=self.phase,
            phase_velocity=self.scaler.state.sigma,
            min_predicted_distance_m=distance,
            solve_time_ms=(time.perf_counter() - started) * 1e3,
            feasible=feasible,
            fallback=fallback,
            done=self.done,
        )

    def _horizon_phases(self, tau: FloatArray, now_s: float) -> FloatArray:
        """Planned phases at ``[0, tau_1, ..., tau_S]`` under the current velocity profile."""
        step = min(self.config.plan_dt_s, float(tau[0]) if tau[0] > 0 else self.config.plan_dt_s)
        times, phases = self.scaler.schedule(float(tau[-1]), max(step, 1e-3), now_s)
        out: FloatArray = np.interp(np.concatenate([[0.0], tau]), times, phases)
        return out

    def _until_released(
        self, tau: FloatArray, obstacles: FloatArray, phases: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Drop horizon steps later than ``goal_hold_s`` after the motion reaches its goal.

        The ProMP ends at its goal, but the robot does not stay there: after the grasp it
        starts the next motion. Constraining the goal for the whole horizon would make a
        person who is *going* to come there later block a robot that is about to leave.
        ``phases`` has shape (S + 1,) (index 0: now); returns the kept ``tau`` (S',),
        ``obstacles`` (S', P, 3) and ``phases`` (S' + 1,).
        """
        arrived = np.flatnonzero(phases[1:] >= 1.0 - 1e-9)
        if arrived.size == 0:
            return tau, obstacles, phases
        limit = tau[arrived[0]] + self.config.goal_hold_s
        keep = max(int(np.sum(tau <= limit)), 1)
        return tau[:keep], obstacles[:keep], phases[: keep + 1]

    def _remaining_grid(self) -> FloatArray:
        z = self.phase
        rest = self._grid[self._grid > z]
        return np.concatenate([[z], rest])

    def _spatial(self, merged: tuple[FloatArray, FloatArray], now_s: float) -> bool:
        tau, obstacles = merged
        # A stopped robot plans at nominal speed: the deformation must clear the way ahead.
        phases = (
            self._horizon_phases(tau, now_s)
            if self.scaler.state.sigma > 0.0
            else np.minimum(self.phase + np.concatenate([[0.0], tau]) / self.promp.duration_s, 1.0)
        )
        tau, obstacles, phases = self._until_released(tau, obstacles, phases)
        basis = self.promp.basis
        # A person who came closer than eps_o to the robot: do not demand more clearance
        # than there is now (that is infeasible and would freeze the robot in the person's
        # way), but never less -- the plan may not get closer than the person is now.
        here = self.current_position()
        clearance_now = float(np.min(np.linalg.norm(obstacles[0] - here, axis=1)))
        eps_o = min(self.config.eps_o_m, max(clearance_now - 1e-3, 0.0))
        problem = DeformationProblem(
            Phi_path=basis(phases),
            obstacles_m=obstacles,
            mean_w=self.promp.mean_w,
            var_w=self.promp.var_w,
            w_curr=self.w,
            phi_now=basis(np.array([self.phase]))[0],
            eps_o_m=eps_o,
            eps_w_m2=self.config.eps_w_m**2,
            demo_weights=self.promp.demo_weights,
            Phi_grid=basis(self._remaining_grid()),
            min_height_m=self.config.min_height_m,
            phi_goal=basis(np.array([1.0]))[0],
            goal_tolerance_m=self.config.goal_tolerance_m,
            soft_min_tau_m=self.config.soft_min_tau_m,
        )
        if self._problem_sink is not None:
            self._problem_sink(problem)
        result = deform(
            problem,
            max_iterations=self.config.max_iterations,
            max_time_ms=self.config.max_solve_ms,
        )
        if result.feasible:
            self.w = result.w
        return result.feasible

    def _relax_to_mean(self) -> None:
        """Move back towards ``mu_w`` as far as the jump bound allows (no obstacles known)."""
        phi = self.promp.basis(np.array([self.phase]))[0]
        delta = self.promp.mean_w - self.w
        jump = float(np.linalg.norm(delta.reshape(3, -1) @ phi))
        alpha = 1.0 if jump <= self.config.eps_w_m else self.config.eps_w_m / jump
        self.w = self.w + alpha * delta

    def _temporal(self, merged: tuple[FloatArray, FloatArray] | None, now_s: float) -> None:
        if merged is None:
            self.scaler.update(math.inf, now_s)
            return
        tau, obstacles = merged
        # Would the robot, going on at full speed, come within the stop distance of the
        # person at about the same time (particles of nearby steps)? A person who will be
        # at a spot only after the robot has passed it does not block it.
        phases = np.minimum(self.phase + np.concatenate([[0.0], tau]) / self.promp.duration_s, 1.0)
        tau, obstacles, phases = self._until_released(tau, obstacles, phases)
        path = self.promp.positions(phases, self.w)  # (S' + 1, 3)
        distance = timed_distances(path, obstacles, self.config.time_window_steps)
        z_stop = stop_phase(distance, phases, self.config.stop_distance_m)
        self.scaler.update(100.0 * z_stop if math.isfinite(z_stop) else math.inf, now_s)

    def _predicted_distance(
        self, merged: tuple[FloatArray, FloatArray] | None, now_s: float
    ) -> float:
        if merged is None:
            return math.inf
        tau, obstacles = merged
        y = self.promp.positions(self._horizon_phases(tau, now_s), self.w)
        d, _, _ = segment_distances(y[:-1], y[1:], obstacles)
        return float(d.min())
