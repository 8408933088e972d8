"""Belief over the current goal and particle prediction (thesis eq. 3.12-3.13, section 3.2.3).

Notation: filtered wrist positions :math:`\\mathbf{o}_t` (3,), goals
:math:`\\mathbf{g}_k` (``goals_m`` (K, 3)), belief :math:`b_t(\\mathbf{g}_k)` (``belief``
(K,), sums to 1), estimated speed :math:`v_h` and sample interval :math:`\\Delta t`.

**Belief update** (eq. 3.12-3.13). Goal-directed motion predicts

.. math:: \\hat{\\mathbf{o}}_k = \\mathbf{o}_{t-1} + \\frac{\\mathbf{g}_k - \\mathbf{o}_{t-1}}
          {\\|\\mathbf{g}_k - \\mathbf{o}_{t-1}\\|} \\min(v_h \\Delta t,
          \\|\\mathbf{g}_k - \\mathbf{o}_{t-1}\\|)

(the step is capped so a goal is not overshot), and
:math:`p(\\mathbf{o}_t | \\mathbf{g}_k) = \\mathcal{N}(\\mathbf{o}_t | \\hat{\\mathbf{o}}_k,
\\sigma_k^2 I)`. The noise variance grows with the interval, :math:`\\sigma_k^2 = D
\\Delta t` (``diffusion_m2_s``), so the evidence per second does not depend on the frame
rate or on dropped frames. Within ``capture_radius_m`` of a goal the direction to its mean
says little (the person reaches for a part somewhere in the box, and may pass the mean), so
there only motion *away* from the goal counts as residual. The prior
:math:`p(\\mathbf{g}_k | \\mathbf{b}_t)` is :math:`(1 - \\epsilon) b_t + \\epsilon \\tau` with
the (floored) transition row :math:`\\tau` of the last visited goal (``prior_mix``
:math:`\\epsilon`): without it a belief that has converged to 1 could never follow a change
of mind. All in log space.

**Prediction.** M particles start at :math:`\\mathbf{o}_t`. A moving person's particles
draw their goal from :math:`b_t`; a resting person's wait out the rest of the mean stay and
then draw the next goal from the transition row of the goal they rest at (stays are learned
per goal: assembling at B takes longer than grasping at D). Each particle
moves straight at its own speed (log-normal around the larger of :math:`v_h` and the
learned reach speed -- arriving early is the conservative error for a robot), with
random-walk noise, and on arrival stays for the mean stay, then samples its next goal from
the transition probabilities (eq. 3.14-3.15). All M particles and S times of one leg are
evaluated together, so the loop runs over legs, not steps.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["belief_update", "predict_particles"]

Array = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
IntArray = npt.NDArray[np.intp]
_LOG_2PI = math.log(2.0 * math.pi)


SCALAR_MAX_GOALS = 8  # up to this K the per-frame update runs on plain floats


def belief_update(
    belief: Array,
    prior: Array,
    prior_mix: float,
    o_prev_m: Vec3 | Array,
    o_t_m: Vec3 | Array,
    speed_m_s: float,
    dt_s: float,
    goals_m: Array,
    diffusion_m2_s: float,
    capture_radius_m: float = 0.0,
) -> tuple[Array, Array]:
    """One Bayes step of eq. (3.12) with the motion model of eq. (3.13).

    Runs 150 times a second per subject. For a handful of goals numpy's per-call overhead
    (~1 us per ufunc, ~25 calls) costs more than the arithmetic, so up to
    :data:`SCALAR_MAX_GOALS` goals the same equations run on plain floats; beyond that they
    are vectorised over goals. Both give the same numbers (tested).

    Args:
        belief: :math:`b_t`, shape (K,).
        prior: transition row :math:`\\tau`, shape (K,), sums to 1.
        prior_mix: :math:`\\epsilon` in [0, 1].
        o_prev_m, o_t_m: :math:`\\mathbf{o}_{t-1}`, :math:`\\mathbf{o}_t`, (3,).
        speed_m_s: :math:`v_h`; dt_s: :math:`\\Delta t` > 0.
        goals_m: :math:`\\mathbf{g}_k`, shape (K, 3).
        diffusion_m2_s: :math:`D` with :math:`\\sigma_k^2 = D \\Delta t`.
        capture_radius_m: within this distance of :math:`\\mathbf{g}_k` the residual is
            only the speed *away* from it (see the module docstring); 0 disables.

    Returns:
        ``(b_{t+1} (K,), log-likelihoods (K,))``.
    """
    args = (belief, prior, prior_mix, o_prev_m, o_t_m, speed_m_s, dt_s, goals_m)
    if goals_m.shape[0] <= SCALAR_MAX_GOALS:
        return _belief_scalar(*args, diffusion_m2_s, capture_radius_m)
    return _belief_vectorised(*args, diffusion_m2_s, capture_radius_m)


def _belief_vectorised(
    belief: Array,
    prior: Array,
    prior_mix: float,
    o_prev_m: Vec3 | Array,
    o_t_m: Vec3 | Array,
    speed_m_s: float,
    dt_s: float,
    goals_m: Array,
    diffusion_m2_s: float,
    capture_radius_m: float,
) -> tuple[Array, Array]:
    delta = goals_m - np.asarray(o_prev_m)  # (K, 3)
    dist = np.sqrt(np.add.reduce(delta * delta, axis=1))
    scale = np.minimum(speed_m_s * dt_s, dist) / np.maximum(dist, 1e-9)
    moved = np.asarray(o_t_m) - np.asarray(o_prev_m)
    resid = moved - delta * scale[:, None]  # o_t - o_hat_k
    r2 = np.add.reduce(resid * resid, axis=1)
    if capture_radius_m > 0.0:
        # inside a goal's region only moving away from it is evidence against it
        inside = dist < capture_radius_m
        if inside.any():
            away = np.maximum(-(delta @ moved) / np.maximum(dist, 1e-9), 0.0)
            r2 = np.where(inside, away * away, r2)
    var = diffusion_m2_s * dt_s
    loglik = r2 * (-0.5 / var) - 1.5 * (_LOG_2PI + math.log(var))
    mixed = (1.0 - prior_mix) * belief + prior_mix * prior
    # a zero prior (e.g. no self-transition) must stay zero, without a log(0) warning
    log_post = np.log(np.maximum(mixed, 1e-300)) + loglik
    post = np.exp(log_post - log_post.max())
    out: Array = post / post.sum()
    return out, loglik


def _belief_scalar(
    belief: Array,
    prior: Array,
    prior_mix: float,
    o_prev_m: Vec3 | Array,
    o_t_m: Vec3 | Array,
    speed_m_s: float,
    dt_s: float,
    goals_m: Array,
    diffusion_m2_s: float,
    capture_radius_m: float,
) -> tuple[Array, Array]:
    px, py, pz = (float(v) for v in o_prev_m)
    tx, ty, tz = (float(v) for v in o_t_m)
    mx, my, mz = tx - px, ty - py, tz - pz
    reach = speed_m_s * dt_s
    var = diffusion_m2_s * dt_s
    half_inv_var = -0.5 / var
    const = -1.5 * (_LOG_2PI + math.log(var))
    keep = 1.0 - prior_mix
    logliks: list[float] = []
    log_post: list[float] = []
    for (gx, gy, gz), b, tau in zip(goals_m.tolist(), belief.tolist(), prior.tolist(), strict=True):
        dx, dy, dz = gx - px, gy - py, gz - pz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        safe = dist if dist > 1e-9 else 1e-9
        if dist < capture_radius_m:
            away = -(dx * mx + dy * my + dz * mz) / safe
            r2 = away * away if away > 0.0 else 0.0
        else:
            f = (reach if reach < dist else dist) / safe
            rx, ry, rz = mx - dx * f, my - dy * f, mz - dz * f
            r2 = rx * rx + ry * ry + rz * rz
        ll = r2 * half_inv_var + const
        logliks.append(ll)
        mixed = keep * b + prior_mix * tau
        log_post.append(math.log(mixed if mixed > 1e-300 else 1e-300) + ll)
    peak = max(log_post)
    weights = [math.exp(v - peak) for v in log_post]
    total = sum(weights)
    return np.array([w / total for w in weights]), np.array(logliks)


def _categorical(rng: np.random.Generator, rows: Array) -> IntArray:
    """One index per row of ``rows`` (n, K), each row a probability vector."""
    cum = np.cumsum(rows, axis=1)
    u = rng.random(rows.shape[0]) * cum[:, -1]
    idx: IntArray = np.minimum((u[:, None] > cum).sum(axis=1), rows.shape[1] - 1)
    return idx


def predict_particles(
    rng: np.random.Generator,
    start_m: Vec3,
    velocity_m_s: Vec3,
    times_s: Array,
    start_time_s: float,
    goals_m: Array,
    belief: Array,
    transitions: Array,
    m_particles: int,
    *,
    resting_at: int,
    rest_elapsed_s: float,
    reach_speed_m_s: float,
    dwell_s: Array,
    speed_spread: float,
    position_noise_m: float,
) -> Array:
    """Roll M particles through the predicted times.

    Each particle's future is a chain of *legs*: wait (``dwell``), then a straight reach at
    constant speed to its goal, then the next goal from the transition row. A leg is
    evaluated for all M particles and all S times at once (``(M, S)`` arrays), so the loop
    runs over legs (2-3 within a typical horizon), not over steps. Random-walk position
    noise is added on top.

    Args:
        rng: the generator that draws goals, speeds and noise.
        start_m: :math:`\\mathbf{o}_t`, (3,), at ``start_time_s``.
        velocity_m_s: current velocity, (3,) (its norm is :math:`v_h`; with no goal
            known the particles extrapolate it).
        times_s: absolute predicted times, shape (S,), increasing, after ``start_time_s``.
        goals_m: shape (K, 3); belief: shape (K,); transitions: ``P`` shape (K, K).
        m_particles: M.
        resting_at: index of the goal the person rests at, or -1 when moving.
        rest_elapsed_s: how long the current rest has lasted.
        reach_speed_m_s: learned typical reach speed.
        dwell_s: learned mean stay at each goal, shape (K,).
        speed_spread: log-normal sigma of the particle speeds (and stays).
        position_noise_m: random-walk std per predicted step.

    Returns:
        Particle positions, shape (M, S, 3).
    """
    tau = times_s - start_time_s  # (S,) relative times
    s_steps = tau.shape[0]
    start = np.array(start_m)
    noise = rng.standard_normal((m_particles, s_steps, 3)) * position_noise_m
    walk = np.cumsum(noise, axis=1)
    k = goals_m.shape[0]
    if k == 0:
        # Nothing learned yet: constant velocity with noise.
        out: Array = start + tau[None, :, None] * np.array(velocity_m_s) + walk
        return out
    spread = np.exp(rng.standard_normal(m_particles) * speed_spread)
    if resting_at >= 0:
        goal = _categorical(rng, np.broadcast_to(transitions[resting_at], (m_particles, k)))
        leg_start = np.maximum(dwell_s[resting_at] - rest_elapsed_s, 0.0) * spread
        speed = reach_speed_m_s * spread
    else:
        goal = _categorical(rng, np.broadcast_to(belief, (m_particles, k)))
        leg_start = np.zeros(m_particles)
        # arriving early is the conservative error for a robot: never slower than usual
        speed_h = math.sqrt(sum(v * v for v in velocity_m_s))
        speed = max(speed_h, reach_speed_m_s) * spread
    out = np.empty((m_particles, s_steps, 3))
    origin = np.broadcast_to(start, (m_particles, 3))
    valid_from = np.full(m_particles, -np.inf)  # a leg covers times in [valid_from, next)
    horizon = float(tau[-1])
    for _ in range(s_steps + 2):  # at most one new leg per step can start in the horizon
        target = goals_m[goal]  # (M, 3)
        delta = target - origin
        dist = np.sqrt(np.add.reduce(delta * delta, axis=1))
        arrive = leg_start + dist / speed  # (M,)
        rate = speed / np.maximum(dist, 1e-9)  # fraction of the leg per second
        progress = np.clip((tau[None, :] - leg_start[:, None]) * rate[:, None], 0.0, 1.0)
        next_start = arrive + dwell_s[goal] * spread
        covered = (tau[None, :] >= valid_from[:, None]) & (tau[None, :] < next_start[:, None])
        legs = origin[:, None, :] + progress[:, :, None] * delta[:, None, :]
        np.copyto(out, legs, where=covered[:, :, None])
        if float(next_start.min()) > horizon:
            break
        valid_from = next_start
        origin = target
        leg_start = next_start
        goal = _categorical(rng, transitions[goal])
        speed = reach_speed_m_s * spread
    out += walk
    return out
