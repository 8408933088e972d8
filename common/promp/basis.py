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

    def __call__(self, phase: npt.ArrayLike) -> Array:
        """:math:`\\Phi`, shape ``(T, N)`` for phase values ``(T,)`` (the thesis' Phi^T)."""
        z = np.asarray(phase, dtype=np.float64)
        if z.ndim != 1:
            raise ValueError(f"phase must have shape (T,), got {z.shape}")
        d = (z[:, None] - self.centres[None, :]) * (1.0 / self.h)
        e = -0.5 * d * d
        # Far from every centre all exps underflow (0 / 0): subtract the row maximum of
        # the exponent there. Within 30 h of [0, 1] (and centres closer than 20 h apart)
        # the largest term stays above exp(-450), so the shift is skipped: it is most of
        # the cost of the call, which runs at every decision.
        margin = 30.0 * self.h
        if not (
            self.width >= 0.05
            and z.size
            and float(z.min()) > -margin
            and float(z.max()) < 1.0 + margin
        ):
            e -= e.max(axis=1, keepdims=True)
        b = np.exp(e)
        out: Array = b / b.sum(axis=1, keepdims=True)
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
