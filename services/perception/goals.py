"""Incremental Gaussian mixture over motion goals (thesis eq. 3.9-3.11, Engel & Heinen 2010).

Notation: zero-velocity points :math:`\\mathbf{p}_i \\in \\mathbb{R}^3`; goal components
:math:`k = 1..K` with mean :math:`\\boldsymbol{\\mu}_k^g` (``means_m`` (K, 3)), covariance
:math:`\\boldsymbol{\\Sigma}_k^g` (``covariances_m2`` (K, 3, 3)), support :math:`s_k`
(``supports`` (K,)) and uninformed priors :math:`\\alpha_k = 1/K` (eq. 3.9).

For each new point:

* **Novelty** (eq. 3.11). The thesis creates a component when every likelihood
  :math:`p(\\mathbf{p}_i | k)` is below :math:`P_{new}`. A raw density threshold depends on
  the covariance's scale, so it is applied as a squared Mahalanobis distance against the
  chi-square(3) quantile ``novelty_quantile``: the point is novel when it lies outside the
  ``novelty_quantile`` region of every component. A new component gets
  :math:`\\boldsymbol{\\mu} = \\mathbf{p}_i`, :math:`\\boldsymbol{\\Sigma} = \\Sigma_{init}
  = \\sigma_{init}^2 I`, :math:`s = 1`.
* **E-step** (eq. 3.10), in log space with log-sum-exp: responsibilities
  :math:`r_k = p(g_k | \\mathbf{p}_i)`.
* **M-step**: :math:`s_k \\mathrel{+}= r_k`, :math:`v_k = r_k / s_k`,
  :math:`\\boldsymbol{\\mu}_k \\mathrel{+}= v_k \\mathbf{e}` with
  :math:`\\mathbf{e} = \\mathbf{p}_i - \\boldsymbol{\\mu}_k^{old}`, and
  :math:`\\boldsymbol{\\Sigma}_k = (1 - v_k)\\boldsymbol{\\Sigma}_k + v_k (1 - v_k)
  \\mathbf{e}\\mathbf{e}^T`. This is the thesis' covariance update with its mean-shift
  correction written so that the recursion is the exact weighted sample covariance
  (:math:`v_k (\\mathbf{p}_i - \\boldsymbol{\\mu}_k)(\\cdot)^T + (1 - v_k)
  \\Delta\\boldsymbol{\\mu}\\Delta\\boldsymbol{\\mu}^T` with the *new* mean is the same
  matrix); it can never leave the PSD cone.
* Densities use :math:`\\boldsymbol{\\Sigma}_k + \\sigma_{floor}^2 I` (``floor_std_m``), so a
  goal learned from identical points stays positive definite; published covariances are
  these floored ones.
* **Outliers**: a component that has not reached :math:`s_k^{min}` (``min_support``) after
  ``lifetime_points`` further points is deleted.

Every component has a stable integer id (never reused) so beliefs and transition counts
survive additions and deletions. Gaussians are :class:`kobo.common.gaussian.Gaussian`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import special

from kobo.common.gaussian import Gaussian
from kobo.services.perception.config import GoalModelConfig

__all__ = ["GoalSnapshot", "GoalUpdate", "IncrementalGoalModel"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class GoalSnapshot:
    """Read-only view of the goal GMM.

    Attributes:
        ids: (K,) stable goal ids.
        means_m: shape (K, 3).
        covariances_m2: shape (K, 3, 3), floored.
        supports: shape (K,), :math:`s_k`.
        ages: shape (K,), zero-velocity points seen since each component was created.
        version: increases whenever the model changes.
    """

    ids: tuple[int, ...]
    means_m: Array
    covariances_m2: Array
    supports: Array
    ages: npt.NDArray[np.int64]
    version: int

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, slots=True, eq=False)
class GoalUpdate:
    """Outcome of one zero-velocity point.

    Attributes:
        goal_id: id of the component that explains the point best (or was created for it).
        created: a component was created (eq. 3.11).
        deleted: ids deleted as outliers at this point.
        responsibilities: shape (K_before,), eq. (3.10) over the components before the
            update (empty when the point was novel).
    """

    goal_id: int
    created: bool
    deleted: tuple[int, ...]
    responsibilities: Array


class IncrementalGoalModel:
    """The goal tracker's GMM; see the module docstring for the update equations."""

    def __init__(self, config: GoalModelConfig) -> None:
        self.config = config
        self._means = np.zeros((0, 3))
        self._covs = np.zeros((0, 3, 3))
        self._supports = np.zeros(0)
        self._ages = np.zeros(0, dtype=np.int64)
        self._ids: list[int] = []
        self._next_id = 0
        self.version = 0
        self._d2_new = 2.0 * float(special.gammaincinv(1.5, config.novelty_quantile))  # chi2(3)
        self._floor = config.floor_std_m**2 * np.eye(3)

    # --- views -----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._ids)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self._ids)

    @property
    def means_m(self) -> Array:
        """shape (K, 3), a copy."""
        return self._means.copy()

    @property
    def next_id(self) -> int:
        return self._next_id

    def snapshot(self) -> GoalSnapshot:
        means = self._means.copy()
        covs = self._covs + self._floor
        supports = self._supports.copy()
        ages = self._ages.copy()
        for a in (means, covs, supports, ages):
            a.setflags(write=False)
        return GoalSnapshot(tuple(self._ids), means, covs, supports, ages, self.version)

    def gaussians(self) -> list[Gaussian]:
        """The K components with floored covariances."""
        return [
            Gaussian.from_cov(m, c + self._floor)
            for m, c in zip(self._means, self._covs, strict=True)
        ]

    def log_responsibilities(self, point_m: npt.ArrayLike) -> tuple[Array, Array]:
        """``(log r (K,), squared Mahalanobis distances (K,))`` of one point (eq. 3.10)."""
        p = np.asarray(point_m, dtype=np.float64)
        if len(self) == 0:
            return np.zeros(0), np.zeros(0)
        comps = self.gaussians()
        log_pdf = np.array([float(g.logpdf(p)) for g in comps])
        d2 = np.array([float(g.mahalanobis_sq(p)) for g in comps])
        log_joint = log_pdf - math.log(len(comps))  # alpha_k = 1 / K
        peak = float(log_joint.max())
        log_r = log_joint - (peak + math.log(float(np.exp(log_joint - peak).sum())))
        return log_r, d2

    # --- learning --------------------------------------------------------------------------
    def observe(self, point_m: npt.ArrayLike) -> GoalUpdate:
        """Absorb one zero-velocity point ``(3,)`` (eq. 3.10-3.11) and delete outliers."""
        p = np.array(point_m, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"a zero-velocity point must be 3 finite numbers, got {p!r}")
        log_r, d2 = self.log_responsibilities(p)
        novel = len(self) == 0 or bool(np.all(d2 > self._d2_new))
        self._ages = self._ages + 1
        if novel and len(self) < self.config.max_goals:
            goal_id = self._add(p, self.config.init_std_m**2 * np.eye(3), 1.0)
            created = True
            r = np.zeros(0)
        else:
            r = np.exp(log_r)
            s = self._supports + r
            v = r / s
            e = p - self._means  # (K, 3), against the old means
            self._means = self._means + v[:, None] * e
            outer = e[:, :, None] * e[:, None, :]
            self._covs = (1.0 - v)[:, None, None] * self._covs + (v * (1.0 - v))[
                :, None, None
            ] * outer
            self._supports = s
            goal_id = self._ids[int(np.argmax(r))]
            created = False
        deleted = self._delete_outliers(keep=goal_id)
        self.version += 1
        return GoalUpdate(goal_id, created, deleted, r)

    def seed(self, means_m: npt.ArrayLike, std_m: float = 0.02, support: float = 10.0) -> None:
        """Replace the model by known goals (K, 3) with isotropic ``std_m`` (benchmarks)."""
        means = np.array(means_m, dtype=np.float64)
        if means.ndim != 2 or means.shape[1] != 3 or not np.all(np.isfinite(means)):
            raise ValueError(f"goal means must be finite with shape (K, 3), got {means.shape}")
        if std_m <= 0.0 or support <= 0.0:
            raise ValueError("std_m and support must be positive")
        self._means = np.zeros((0, 3))
        self._covs = np.zeros((0, 3, 3))
        self._supports = np.zeros(0)
        self._ages = np.zeros(0, dtype=np.int64)
        self._ids = []
        for m in means:
            self._add(m, max(std_m**2 - self.config.floor_std_m**2, 0.0) * np.eye(3), support)
        self.version += 1

    def restore(
        self,
        ids: tuple[int, ...],
        means_m: Array,
        covariances_m2: Array,
        supports: Array,
        ages: npt.NDArray[np.int64],
        next_id: int,
    ) -> None:
        """Load a persisted model (raw, unfloored covariances)."""
        k = len(ids)
        if (
            means_m.shape != (k, 3)
            or covariances_m2.shape != (k, 3, 3)
            or supports.shape != (k,)
            or ages.shape != (k,)
            or (k and next_id <= max(ids))
            or len(set(ids)) != k
        ):
            raise ValueError("inconsistent goal model state")
        if not (np.all(np.isfinite(means_m)) and np.all(np.isfinite(covariances_m2))):
            raise ValueError("goal model state has non-finite numbers")
        self._ids = list(ids)
        self._means = means_m.astype(np.float64, copy=True)
        self._covs = covariances_m2.astype(np.float64, copy=True)
        self._supports = supports.astype(np.float64, copy=True)
        self._ages = ages.astype(np.int64, copy=True)
        self._next_id = next_id
        self.version += 1

    def raw_state(self) -> tuple[tuple[int, ...], Array, Array, Array, npt.NDArray[np.int64]]:
        """``(ids, means (K,3), raw covariances (K,3,3), supports (K,), ages (K,))`` copies."""
        return (
            tuple(self._ids),
            self._means.copy(),
            self._covs.copy(),
            self._supports.copy(),
            self._ages.copy(),
        )

    # --- internals -------------------------------------------------------------------------
    def _add(self, mean: Array, cov: Array, support: float) -> int:
        goal_id = self._next_id
        self._next_id += 1
        self._ids.append(goal_id)
        self._means = np.vstack([self._means, mean[None, :]])
        self._covs = np.concatenate([self._covs, cov[None, :, :]])
        self._supports = np.append(self._supports, support)
        self._ages = np.append(self._ages, np.int64(0))
        return goal_id

    def _delete_outliers(self, keep: int) -> tuple[int, ...]:
        cfg = self.config
        ids = np.array(self._ids, dtype=np.int64)
        doomed = (self._ages >= cfg.lifetime_points) & (self._supports < cfg.min_support)
        doomed &= ids != keep
        if not np.any(doomed):
            return ()
        alive = ~doomed
        deleted = tuple(int(i) for i in ids[doomed])
        self._ids = [int(i) for i in ids[alive]]
        self._means = self._means[alive]
        self._covs = self._covs[alive]
        self._supports = self._supports[alive]
        self._ages = self._ages[alive]
        return deleted
