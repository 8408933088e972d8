"""Synthetic wrist streams with known stops: minimum-jerk reaches between waypoints."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def reach_and_stop(
    waypoints_m: npt.ArrayLike,
    *,
    move_s: float = 0.8,
    stop_s: float = 0.8,
    rate_hz: float = 150.0,
    noise_m: float = 0.01,
    seed: int = 0,
    t0_s: float = 1000.0,
) -> tuple[Array, Array, Array]:
    """Rest ``stop_s`` at each waypoint (W, 3), reaching between them in ``move_s``.

    Returns ``(times_s (T,), noisy positions (T, 3), clean positions (T, 3))`` with i.i.d.
    Gaussian marker noise of ``noise_m`` per axis.
    """
    points = np.asarray(waypoints_m, dtype=np.float64)
    pieces: list[Array] = []
    n_stop = round(stop_s * rate_hz)
    n_move = round(move_s * rate_hz)
    for i, p in enumerate(points):
        pieces.append(np.repeat(p[None, :], n_stop, axis=0))
        if i + 1 < len(points):
            s = (np.arange(1, n_move + 1) / n_move)[:, None]
            m = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
            pieces.append(p + (points[i + 1] - p) * m)
    clean = np.concatenate(pieces)
    times = t0_s + np.arange(clean.shape[0]) / rate_hz
    rng = np.random.default_rng(seed)
    noisy = clean + rng.normal(0.0, noise_m, clean.shape)
    return times, noisy, clean
