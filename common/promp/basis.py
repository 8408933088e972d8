"""Normalised radial basis functions over an explicit phase (thesis eq. 1.1-1.2).

Notation: phase :math:`z \\in [0, 1]` (0: start, 1: end of the movement), ``N`` basis
functions with centres :math:`c_i` evenly spaced on ``[0, 1]`` and width :math:`h`:

.. math:: b_i(z) = \\exp(-(z - c_i)^2 / (2 h^2)), \\qquad \\phi_i(z) = b_i(z) / \\sum_j b_j(z).

The basis always takes phase values: a partial observation keeps the phase of its samples
(e.g. 0 .. 0.4) and is never stretched so that its last sample lands at 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

__all__ = ["RBFBasis", "phase_from_times"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RBFBasis:
    """``n_basis`` normalised Gaussian RBFs; ``width`` is :math:`h` in units of the spacing."""

    n_basis: int = 8
    width: float = 1.0

    def __post_init__(self) -> None:
        if self.n_basis < 2:
            raise ValueError("n_basis must be at least 2")
        if self.width <= 0.0:
            raise ValueError("width must be positive")

    @cached_property
    def centres(self) -> Array:
        """:math:`c_i`, shape ``(N,)`` (read-only)."""
        out = np.linspace(0.0, 1.0, self.n_basis)
        out.setflags(write=False)
        return out

    @cached_property
    def h(self) -> float:
        """Width :math:`h` in phase units."""
        return self.width / (self.n_basis - 1)

    @cached_property
    def _steps(self) -> Array:
        """:math:`\\exp(-(c_i^2 - c_{i-1}^2) / (2 h^2))`, shape ``(N,)`` (first entry 1), the
        constant factors of the recurrence in :meth:`__call__`."""
        c2 = self.centres**2
        out = np.exp(-0.5 * np.diff(c2, prepend=0.0) / self.h**2)
        out.setflags(write=False)
        return out

    @cached_property
    def _recurrence(self) -> tuple[float, bool]:
        """``(dc / h^2, usable)`` of the recurrence in :meth:`__call__`: its rate, and
        whether its factors stay within exp(+-600) on phases in [-1, 2]."""
        inv_h2 = 1.0 / (self.h * self.h)
        dc = float(self.centres[1] - self.centres[0])
        return dc * inv_h2, 2.0 * inv_h2 < 600.0

    def __call__(self, phase: npt.ArrayLike) -> Array:
        """:math:`\\Phi`, shape ``(T, N)`` for phase values ``(T,)`` (the thesis' Phi^T)."""
        z = np.asarray(phase, dtype=np.float64)
        if z.ndim != 1:
            raise ValueError(f"phase must have shape (T,), got {z.shape}")
        if z.size:
            lo, hi = float(z.min()), float(z.max())
        else:
            lo = hi = 0.0
        rate, usable = self._recurrence
        if usable and lo >= -1.0 and hi <= 2.0:
            # The row factor exp(-z^2 / 2h^2) cancels in the normalisation, so b_i(z) can be
            # taken as exp((z c_i - c_i^2 / 2) / h^2); with evenly spaced centres that is
            # b_{i-1}(z) q(z) exp(-(c_i^2 - c_{i-1}^2) / 2h^2) with q = exp(z dc / h^2): one
            # exp per sample instead of N (the basis runs at every decision, on G K T phases).
            # Every factor stays within exp(+-600) on this range, so nothing over- or
            # underflows.
            # Basis-major layout: the recurrence runs over N rows of T contiguous values.
            bt = np.multiply.outer(self._steps, np.exp(z * rate))
            bt[0] = 1.0  # the first step factor is 1
            if z.size < 200:  # the same running product; numpy's per-call overhead dominates
                np.cumprod(bt, axis=0, out=bt)
            else:  # row by row: 1.35x faster than numpy's cumprod at 810 phases
                for i in range(1, self.n_basis):
                    np.multiply(bt[i - 1], bt[i], out=bt[i])
            bt /= bt.sum(axis=0)
            fast: Array = np.ascontiguousarray(bt.T)
            return fast
        d = (z[:, None] - self.centres[None, :]) * (1.0 / self.h)
        e = -0.5 * d * d
        # Far from every centre all exps underflow (0 / 0): subtract the row maximum of
        # the exponent there. Within 30 h of [0, 1] (and centres closer than 20 h apart)
        # the largest term stays above exp(-450), so the shift is skipped.
        margin = 30.0 * self.h
        if not (self.width >= 0.05 and z.size and lo > -margin and hi < 1.0 + margin):
            e -= e.max(axis=1, keepdims=True)
        out: Array = np.exp(e)
        out /= out.sum(axis=1, keepdims=True)
        return out


def phase_from_times(times_s: npt.ArrayLike) -> Array:
    """Phase of a complete movement from its sample times ``(T,)``: ``(t - t_0) / (t_T - t_0)``."""
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise ValueError("times must have shape (T,) with T >= 2")
    span = t[-1] - t[0]
    if not span > 0.0:
        raise ValueError("times must increase")
    out: Array = (t - t[0]) / span
    return out
