"""Incremental open-ended mixture of Interaction ProMPs (thesis Algorithm 1, eq. 2.5-2.12).

Notation: ``P = Dh N`` human-weight dims, ``Q = (Dh + Dr) N`` stacked dims.
Component ``k`` keeps the expert (Interaction ProMP) mean :math:`\\mu^e_k` ``(Q,)``, the raw
recursive covariance :math:`C^e_k` ``(Q, Q)``, the support :math:`s_k` and the age
:math:`v_k`. The gating component is the human block of the expert: eq. (2.7) and (2.8)
apply the same :math:`\\gamma_k, \\tilde\\gamma_k` to both, so :math:`\\mu^g_k = \\mu^e_k[:P]`
and :math:`C^g_k = C^e_k[:P, :P]` hold exactly, and the gating Cholesky factor is the
leading block of the expert's. The covariance used for densities is
:math:`\\Sigma_k = C_k + \\mathrm{diag}(f)` with the configured variance floor ``f``.

- E-step, eq. (2.5), in log space: :math:`\\log\\lambda_{kn} = \\log\\alpha_k +
  \\log\\mathcal{N}(w^h_n|\\mu^g_k,\\Sigma^g_k) - \\mathrm{logsumexp}_j(\\cdot)`.
- Novelty (Algorithm 1, "p(w|k) < T_nov for all k"): dimension-aware, the squared
  Mahalanobis distance against the chi-square quantile, see :mod:`kobo.services.skills.config`.
  A novel demonstration starts a component with :math:`\\Sigma_{init}` (eq. 2.9).
- M-step, eq. (2.6)-(2.8), with the fast shift :math:`\\tilde\\gamma_k = \\gamma_k +
  e^{-s_k}\\lambda_{kn}`; components with :math:`\\lambda_{kn} < 10^{-12}` only age (their
  update would change nothing at double precision), which keeps the cost per demonstration
  flat in the number of demonstrations.
- Merging, eq. (2.10)-(2.12), with the consolidating threshold :math:`T_{merge} s_i^\\beta`.
  Eq. (2.12) as printed reduces to :math:`(s_i^2\\Sigma_i + s_j^2\\Sigma_j)/(s_i+s_j)^2`
  (its outer-product term equals :math:`\\mu_{ij}\\mu_{ij}^T`), which shrinks the merged
  covariance; we use the moment-matched merge it is meant to be,
  :math:`\\Sigma_{ij} = \\sum_{c \\in \\{i,j\\}} s_c(\\Sigma_c + \\mu_c\\mu_c^T)/(s_i+s_j)
  - \\mu_{ij}\\mu_{ij}^T`.
- Aging out: components with :math:`v_k > v^{del}_{min}` and :math:`s_k < s_{min}` are removed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy import special

from kobo.common.gaussian import Gaussian, psd_floor, robust_cholesky
from kobo.services.skills.config import LibraryConfig

__all__ = ["Component", "IncrementalMixture", "LearnResult"]

Array = npt.NDArray[np.float64]
_SKIP_RESPONSIBILITY = 1e-12
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class Component:
    """One skill: expert mean ``(Q,)``, raw covariance ``(Q, Q)``, support, age, history."""

    id: int
    mean: Array
    cov_raw: Array
    support: float
    age: int
    expert: Gaussian  # N(mean, cov_raw + diag(floor))
    gating: Gaussian  # on the human weights: the leading (P,) block of the expert
    demo_ids: tuple[str, ...] = ()
    duration_s: float = 0.0  # running mean of the absorbed demonstrations' durations


@dataclass(frozen=True)
class LearnResult:
    """What one call of :meth:`IncrementalMixture.learn` did."""

    kind: str  # "new" or "update"
    component_id: int  # the new component, or the one with the largest responsibility
    responsibilities: tuple[float, ...] = ()  # (K,) before the update (empty for "new")
    merged: tuple[tuple[int, int], ...] = ()  # (kept id, absorbed id)
    removed: tuple[int, ...] = ()
    min_mahalanobis_sq: float = math.inf  # smallest d^2 over the components before learning


@dataclass
class IncrementalMixture:
    """The gating GMM + Interaction-ProMP experts, learned one demonstration at a time."""

    config: LibraryConfig
    n_gate: int  # P
    n_total: int  # Q
    components: list[Component] = field(default_factory=list)
    next_id: int = 0
    demonstrations: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.n_gate <= self.n_total:
            raise ValueError("need 0 < n_gate <= n_total")
        floor = np.full(self.n_total, self.config.floor_var_robot_rad2)
        floor[: self.n_gate] = self.config.floor_var_nu2
        init = np.full(self.n_total, self.config.sigma_init_robot_rad**2)
        init[: self.n_gate] = self.config.sigma_init_nu**2
        self._floor = floor
        self._init = init
        self._novelty_d2 = float(special.chdtri(self.n_gate, self.config.novelty_p))

    # --- derived quantities ----------------------------------------------------------------
    @property
    def novelty_threshold(self) -> float:
        """The chi-square quantile that the squared Mahalanobis distance is compared with."""
        return self._novelty_d2

    def _expert(self, mean: Array, cov_raw: Array) -> Gaussian:
        cov = cov_raw + np.diag(self._floor)
        try:
            chol = robust_cholesky(cov)
        except ValueError:
            # Rounding in the rank-one updates: lift the spectrum to the floor.
            chol = robust_cholesky(
                psd_floor(cov_raw, float(self._floor.min())) + np.diag(self._floor)
            )
        return Gaussian(mean, chol)

    def make_component(
        self,
        id: int,
        mean: npt.ArrayLike,
        cov_raw: npt.ArrayLike,
        support: float,
        age: int,
        demo_ids: Sequence[str] = (),
        duration_s: float = 0.0,
    ) -> Component:
        m = np.array(mean, dtype=np.float64)
        c = np.array(cov_raw, dtype=np.float64)
        if m.shape != (self.n_total,) or c.shape != (self.n_total, self.n_total):
            raise ValueError(f"component must have mean ({self.n_total},) and square cov")
        m.setflags(write=False)
        c.setflags(write=False)
        expert = self._expert(m, c)
        p = self.n_gate
        return Component(
            id,
            m,
            c,
            float(support),
            int(age),
            expert,
            Gaussian(expert.mean[:p], expert.chol[:p, :p]),
            tuple(demo_ids),
            float(duration_s),
        )

    @property
    def supports(self) -> Array:
        return np.array([c.support for c in self.components])

    @property
    def alphas(self) -> Array:
        """Mixture weights :math:`\\alpha_k = s_k / \\sum_j s_j` (eq. 2.7), shape ``(K,)``."""
        s = self.supports
        out: Array = s / s.sum()
        return out

    def log_gate(self, w_h: npt.ArrayLike, d2: Array | None = None) -> Array:
        """:math:`\\log\\alpha_k + \\log\\mathcal{N}(w_h|\\mu^g_k, \\Sigma^g_k)`, shape ``(K,)``.

        ``d2`` (the squared Mahalanobis distances, when already computed) saves the solves.
        """
        maha = self.mahalanobis_sq(w_h) if d2 is None else d2
        log_det = np.array([c.gating.log_det_cov for c in self.components])
        out: Array = np.log(self.alphas) - 0.5 * (self.n_gate * _LOG_2PI + log_det + maha)
        return out

    def responsibilities(self, w_h: npt.ArrayLike, d2: Array | None = None) -> Array:
        """Eq. (2.5) in log space: :math:`\\lambda_k`, shape ``(K,)``, sums to 1."""
        lg = self.log_gate(w_h, d2)
        e = np.exp(lg - lg.max())  # log-sum-exp: the largest term is exp(0) = 1
        out: Array = e / e.sum()
        return out

    def mahalanobis_sq(self, w_h: npt.ArrayLike) -> Array:
        """Squared Mahalanobis distance of ``w_h`` ``(P,)`` to every gating component, ``(K,)``."""
        w = np.asarray(w_h, dtype=np.float64)
        return np.array([float(c.gating.mahalanobis_sq(w)) for c in self.components])

    def is_novel(self, w_h: npt.ArrayLike) -> bool:
        """Novel for every component (Algorithm 1), by the chi-square test."""
        if not self.components:
            return True
        return bool(np.all(self.mahalanobis_sq(w_h) > self._novelty_d2))

    def component(self, component_id: int) -> Component:
        for c in self.components:
            if c.id == component_id:
                return c
        raise KeyError(f"no component {component_id}")

    # --- Algorithm 1 -----------------------------------------------------------------------
    def learn(
        self, w_bar: npt.ArrayLike, demo_id: str = "", duration_s: float = 0.0
    ) -> LearnResult:
        """Integrate one demonstration's stacked weights ``(Q,)`` (Algorithm 1)."""
        w = np.asarray(w_bar, dtype=np.float64)
        if w.shape != (self.n_total,) or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be finite with shape ({self.n_total},)")
        self.demonstrations += 1
        w_h = w[: self.n_gate]
        d2 = self.mahalanobis_sq(w_h) if self.components else np.array([])
        min_d2 = float(d2.min()) if d2.size else math.inf
        if not self.components or bool(np.all(d2 > self._novelty_d2)):
            new = self.make_component(
                self.next_id,
                w,
                np.diag(self._init),
                1.0,
                1,
                (demo_id,) if demo_id else (),
                duration_s,
            )  # eq. (2.9)
            self.next_id += 1
            self.components.append(new)
            removed = self._age_out()
            return LearnResult("new", new.id, (), (), removed, min_d2)
        lam = self.responsibilities(w_h, d2)
        best = self.components[int(np.argmax(lam))].id
        updated = []
        for comp, lk in zip(self.components, lam, strict=True):
            updated.append(
                self._update(comp, w, float(lk), demo_id if comp.id == best else None, duration_s)
            )
        self.components = updated
        merged = self._merge_all()
        removed = self._age_out()
        return LearnResult("update", best, tuple(float(x) for x in lam), merged, removed, min_d2)

    def _update(
        self, comp: Component, w: Array, lam: float, demo_id: str | None, duration_s: float
    ) -> Component:
        """Eq. (2.6)-(2.8) for one component."""
        age = comp.age + 1
        support = comp.support + lam
        ids = comp.demo_ids + ((demo_id,) if demo_id else ())
        if lam < _SKIP_RESPONSIBILITY:
            return replace(comp, age=age, support=support, demo_ids=ids)
        gamma = lam / support
        gamma_t = gamma + math.exp(-support) * lam
        mean_old = comp.mean
        mean = mean_old + gamma * (w - mean_old)
        e = w - mean
        dm = mean - mean_old
        cov = (
            (1.0 - gamma_t) * comp.cov_raw
            + gamma_t * np.outer(e, e)
            - (gamma_t - gamma) * np.outer(dm, dm)
        )
        duration = comp.duration_s + gamma * (duration_s - comp.duration_s)
        return self.make_component(comp.id, mean, cov, support, age, ids, duration)

    def _merge_all(self) -> tuple[tuple[int, int], ...]:
        """Eq. (2.10)-(2.12): merge pairs until none passes the consolidating threshold."""
        merged: list[tuple[int, int]] = []
        log_p = math.log(self.config.merge_p)
        while True:
            best: tuple[float, int, int] | None = None
            means = np.array([c.mean[: self.n_gate] for c in self.components])
            for i, ci in enumerate(self.components):
                if ci.age <= self.config.merge_min_age:
                    continue
                threshold = log_p + self.config.merge_beta * math.log(ci.support)
                if threshold >= 0.0:
                    continue  # consolidated: a tail probability never exceeds 1
                # P(chi2 >= d2) > e^threshold  <=>  d2 < chi2 quantile: one quantile per i,
                # one batched solve for all j, and the tail only for the few candidates.
                d2_max = float(special.chdtri(self.n_gate, math.exp(threshold)))
                d2 = np.atleast_1d(ci.gating.mahalanobis_sq(means))
                for candidate in np.nonzero(d2 < d2_max)[0]:
                    if candidate == i:
                        continue
                    tail = float(special.chdtrc(self.n_gate, d2[candidate]))
                    margin = math.log(tail) - threshold
                    if margin > 0.0 and (best is None or margin > best[0]):
                        best = (margin, i, int(candidate))
            if best is None:
                return tuple(merged)
            _, i, j = best
            a, b = self.components[i], self.components[j]
            keep, gone = (a, b) if a.support >= b.support else (b, a)
            joined = self._merge_pair(keep, gone)
            self.components = [
                joined if c.id == keep.id else c for c in self.components if c.id != gone.id
            ]
            merged.append((keep.id, gone.id))

    def _merge_pair(self, a: Component, b: Component) -> Component:
        s = a.support + b.support
        mean = (a.support * a.mean + b.support * b.mean) / s
        second = (
            a.support * (a.cov_raw + np.outer(a.mean, a.mean))
            + b.support * (b.cov_raw + np.outer(b.mean, b.mean))
        ) / s
        cov = second - np.outer(mean, mean)
        # The durations are running means over the absorbed demonstrations: merge them
        # with the same support weights as the means (arc-length mode times the response
        # with them).
        duration = (a.support * a.duration_s + b.support * b.duration_s) / s
        return self.make_component(
            a.id, mean, cov, s, max(a.age, b.age), a.demo_ids + b.demo_ids, duration
        )

    def _age_out(self) -> tuple[int, ...]:
        cfg = self.config
        gone = tuple(
            c.id
            for c in self.components
            if c.age > cfg.prune_min_age and c.support < cfg.prune_min_support
        )
        if gone:
            self.components = [c for c in self.components if c.id not in gone]
        return gone
