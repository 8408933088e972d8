"""Task-space ProMPs of the robot's refill motions (thesis 3.3.1, fig. 3.6 top row).

Notation: phase ``z`` in [0, 1]; ``N`` normalised RBFs ``phi(z)`` (``kobo.common.promp``); a
demonstration ``k`` with ``T_k`` samples of the end-effector position ``tau_k`` shape
``(T_k, 3)`` gets the stacked ridge weights ``w_k`` shape ``(3 N,)`` (eq. 1.3, 2.3-2.4,
block of axis ``d`` at ``w[d*N:(d+1)*N]``). The weight distribution is
``p(w) = N(mu_w, Sigma_w)``; the spatial deformation (eq. 3.1) only uses its diagonal, so
that is what is kept (plus the demonstrations' weights, the warm starts of eq. 3.1).
Orientation is kept fixed during adaptation, as in the thesis.

Persistence: :meth:`TaskProMP.to_bytes` / :meth:`TaskProMP.from_bytes` (msgspec JSON),
written with ``kobo.common.persist.atomic_write_bytes``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.persist import atomic_write_bytes
from kobo.common.promp.basis import RBFBasis, phase_from_times
from kobo.common.promp.regression import ridge_weights

__all__ = ["TaskProMP", "load_promps", "save_promps"]

FloatArray = npt.NDArray[np.float64]


class _Stored(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    n_basis: int
    width: float
    duration_s: float
    mean_w: list[float]
    var_w: list[float]
    demo_weights: list[list[float]]


@dataclass(frozen=True)
class TaskProMP:
    """A 3-D task-space ProMP with a diagonal weight distribution.

    Attributes:
        name: e.g. ``"F->E"``.
        basis: the RBF basis over phase.
        mean_w: ``mu_w``, shape (3 N,).
        var_w: ``diag(Sigma_w)`` (floored), shape (3 N,).
        demo_weights: ``w_k`` of the demonstrations, shape (K, 3 N).
        duration_s: mean demonstration duration ``T`` (nominal phase velocity ``1 / T``).
    """

    name: str
    basis: RBFBasis
    mean_w: FloatArray
    var_w: FloatArray
    demo_weights: FloatArray
    duration_s: float

    @classmethod
    def fit(
        cls,
        name: str,
        demonstrations: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]],
        n_basis: int = 10,
        width: float = 1.0,
        ridge: float = 1e-6,
        var_floor_m2: float = 1e-6,
    ) -> TaskProMP:
        """Learn from ``(times_s (T_k,), positions_m (T_k, 3))`` demonstrations (K >= 2).

        ``var_floor_m2`` keeps every weight variance positive (the demonstrations agree
        almost exactly at the end points, where the sample variance is ~0).
        """
        if len(demonstrations) < 2:
            raise ValueError("a ProMP needs at least 2 demonstrations")
        basis = RBFBasis(n_basis=n_basis, width=width)
        weights, durations = [], []
        for k, (times, positions) in enumerate(demonstrations):
            t = np.asarray(times, dtype=np.float64)
            y = np.asarray(positions, dtype=np.float64)
            if y.ndim != 2 or y.shape[1] != 3 or y.shape[0] != t.shape[0]:
                raise ValueError(f"demonstration {k}: positions must be (T, 3) matching times")
            if not np.all(np.isfinite(y)):
                raise ValueError(f"demonstration {k} has non-finite positions")
            weights.append(ridge_weights(basis(phase_from_times(t)), y, ridge))
            durations.append(float(t[-1] - t[0]))
        W = np.stack(weights)
        return cls(
            name=name,
            basis=basis,
            mean_w=W.mean(axis=0),
            var_w=W.var(axis=0, ddof=1) + var_floor_m2,
            demo_weights=W,
            duration_s=float(np.mean(durations)),
        )

    @classmethod
    def from_plan(
        cls,
        name: str,
        times_s: npt.ArrayLike,
        positions_m: npt.ArrayLike,
        n_basis: int = 10,
        std_m: float = 0.08,
        detour_m: float = 0.15,
    ) -> TaskProMP:
        """A ProMP around one planned trajectory ``(T,)``, ``(T, 3)`` (no demonstrations).

        The plan's weights are the mean; every weight gets the prior standard deviation
        ``std_m`` (metres: the basis is normalised, so a weight moves its region of the
        path by about that much). Warm-start candidates for eq. 3.1 are the mean and the
        mean bent by a ``sin(pi z)`` detour of ``detour_m`` up, to either side and
        diagonally (stand-ins for the demonstrations a library ProMP would carry).
        """
        t = np.asarray(times_s, dtype=np.float64)
        y = np.asarray(positions_m, dtype=np.float64)
        if t.ndim != 1 or t.size < 2 or y.shape != (t.size, 3):
            raise ValueError(f"plan must be times (T,) and positions (T, 3): {t.shape}, {y.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))) or not np.all(np.diff(t) > 0):
            raise ValueError("plan times must increase and all values be finite")
        if std_m <= 0.0:
            raise ValueError("std_m must be positive")
        basis = RBFBasis(n_basis=n_basis)
        z = phase_from_times(t)
        Phi = basis(z)
        mean = ridge_weights(Phi, y)
        travel = y[-1] - y[0]
        side = np.cross(travel, [0.0, 0.0, 1.0])
        norm = float(np.linalg.norm(side))
        side = side / norm if norm > 1e-9 else np.array([0.0, 1.0, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        bump = np.sin(np.pi * z)[:, None]
        candidates = [mean]
        for direction in (up, side, -side, (up + side) / np.sqrt(2), (up - side) / np.sqrt(2)):
            candidates.append(ridge_weights(Phi, y + detour_m * bump * direction))
        return cls(
            name=name,
            basis=basis,
            mean_w=mean,
            var_w=np.full(mean.shape, std_m**2),
            demo_weights=np.stack(candidates),
            duration_s=float(t[-1] - t[0]),
        )

    @property
    def n_basis(self) -> int:
        return self.basis.n_basis

    def positions(self, phases: npt.ArrayLike, w: FloatArray | None = None) -> FloatArray:
        """End-effector positions ``y(z) = Phi(z) W``, shape (T, 3), for phases (T,)."""
        weights = self.mean_w if w is None else w
        z = np.clip(np.asarray(phases, dtype=np.float64).reshape(-1), 0.0, 1.0)
        out: FloatArray = self.basis(z) @ weights.reshape(3, -1).T
        return out

    def to_bytes(self) -> bytes:
        return msgspec.json.encode(
            _Stored(
                name=self.name,
                n_basis=self.basis.n_basis,
                width=self.basis.width,
                duration_s=self.duration_s,
                mean_w=self.mean_w.tolist(),
                var_w=self.var_w.tolist(),
                demo_weights=self.demo_weights.tolist(),
            )
        )

    @classmethod
    def from_bytes(cls, data: bytes) -> TaskProMP:
        try:
            s = msgspec.json.decode(data, type=_Stored)
        except msgspec.DecodeError as exc:
            raise ValueError(f"not a stored task ProMP: {exc}") from exc
        n = 3 * s.n_basis
        mean = np.asarray(s.mean_w, dtype=np.float64)
        var = np.asarray(s.var_w, dtype=np.float64)
        demos = np.asarray(s.demo_weights, dtype=np.float64).reshape(-1, n)
        if mean.shape != (n,) or var.shape != (n,) or not np.all(var > 0.0):
            raise ValueError(f"stored task ProMP {s.name!r} has inconsistent weight shapes")
        return cls(s.name, RBFBasis(s.n_basis, s.width), mean, var, demos, s.duration_s)


def save_promps(path: Path | str, promps: Sequence[TaskProMP]) -> None:
    """Write the ProMPs atomically as one JSON list."""
    payload = b"[" + b",".join(p.to_bytes() for p in promps) + b"]"
    atomic_write_bytes(path, payload)


def load_promps(path: Path | str) -> dict[str, TaskProMP]:
    """ProMPs saved by :func:`save_promps`, by name."""
    raw = msgspec.json.decode(Path(path).read_bytes())
    if not isinstance(raw, list):
        raise ValueError(f"{path}: expected a JSON list of task ProMPs")
    promps = [TaskProMP.from_bytes(msgspec.json.encode(item)) for item in raw]
    return {p.name: p for p in promps}
