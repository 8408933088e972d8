"""Personal-workspace normalisation and the start-relative transform (thesis eq. 2.15).

From a calibration recording (half circles in the x-y and y-z planes) the per-dimension
bounds :math:`X_{min}, X_{max}` are extracted; only ``z_range_fraction`` of the z range is
kept, measured from its bottom (90 % in the thesis: people stretch further up when
calibrating than when acting; the seated wrist's lowest point is a hard bound). A
trajectory :math:`\\tau` (shape ``(T, D)``, metres) maps to

.. math:: \\tau^n_{norm} = R (\\tau^n - X_{min}) / (X_{max} - X_{min}) - \\tau^0_{norm}

with :math:`R = 10` and the start term only with ``start_relative``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["Workspace", "normalise"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Workspace:
    """Per-dimension bounds ``lower`` / ``upper``, shape ``(D,)`` each."""

    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.lower) != len(self.upper) or not self.lower:
            raise ValueError("workspace bounds must be non-empty and of equal length")
        if any(not hi > lo for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise ValueError("workspace upper bounds must exceed the lower bounds")

    @property
    def dim(self) -> int:
        return len(self.lower)

    @classmethod
    def from_recording(
        cls, points: npt.ArrayLike, z_index: int | None = 2, z_range_fraction: float = 0.9
    ) -> Workspace:
        """Bounds of a calibration recording ``(T, D)``; the ``z_index`` top is lowered."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError("calibration must be a finite (T, D) array with T >= 2")
        lo, hi = p.min(axis=0), p.max(axis=0)
        if z_index is not None and z_index < p.shape[1]:
            hi[z_index] = lo[z_index] + z_range_fraction * (hi[z_index] - lo[z_index])
        if np.any(hi <= lo):
            raise ValueError("calibration does not span every dimension")
        return cls(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def normalise(
    trajectory: npt.ArrayLike,
    workspace: Workspace | None,
    *,
    scale: float = 10.0,
    start_relative: bool = True,
) -> Array:
    """Eq. (2.15) applied to ``trajectory`` ``(T, D)``; a new array of the same shape.

    ``workspace=None`` keeps the raw coordinates (only the start-relative shift applies).
    """
    x = np.asarray(trajectory, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"trajectory must have shape (T, D), got {x.shape}")
    if workspace is not None:
        if workspace.dim != x.shape[1]:
            raise ValueError(f"workspace has {workspace.dim} dims, trajectory {x.shape[1]}")
        lo = np.asarray(workspace.lower)
        hi = np.asarray(workspace.upper)
        out: Array = scale * (x - lo) / (hi - lo)
    else:
        out = x.copy()
    if start_relative:
        out = out - out[0]
    return out
