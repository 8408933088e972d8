"""Incremental open-ended mixture of Interaction ProMPs (thesis Algorithm 1, eq. 2.5-2.12).

Notation: ``P = Dh N`` human-weight dims, ``Q = (Dh + Dr) N`` stacked dims. Component ``k``
keeps the sufficient statistics of the demonstrations it absorbed, weighted by their
responsibilities :math:`\\lambda_{kn}`:

- the support :math:`s_k = \\sum_n \\lambda_{kn}` (eq. 2.6) and the age :math:`v_k`;
- the mean :math:`\\mu_k = \\sum_n \\lambda_{kn} \\bar w_n / s_k` ``(Q,)`` (eq. 2.7-2.8);
- the scatter :math:`M_k = \\sum_n \\lambda_{kn} (\\bar w_n - \\mu_k)(\\bar w_n - \\mu_k)^T`
  ``(Q, Q)`` (kept exactly by the weighted Welford update below).

The expert covariance is the posterior-mean estimate under a conjugate prior centred on
:math:`\\Sigma_{init}` with :math:`\\nu_0` pseudo-demonstrations (``prior_weight``):

.. math:: \\Sigma_k = \\frac{\\nu_0 \\Sigma_{init} + M_k}{\\nu_0 + s_k - 1} + \\mathrm{diag}(f)

so a new component (:math:`s_k = 1`, :math:`M_k = 0`, eq. 2.9) has exactly
:math:`\\Sigma_{init}`, and the prior's share :math:`\\nu_0 / (\\nu_0 + s_k - 1)` falls as
demonstrations arrive: with 8 demonstrations and :math:`\\nu_0 = 1` the human-robot
cross-covariance is 7/8 of the empirical one, where the prior (diagonal, so no coupling)
kept it near zero before. ``f`` is a small variance floor that keeps the factorisation
definite. The gating component is the human block of the expert: :math:`\\mu^g_k =
\\mu_k[:P]`, :math:`\\Sigma^g_k = \\Sigma_k[:P, :P]`, and its Cholesky factor is the leading
block of the expert's.

- E-step, eq. (2.5), in log space: :math:`\\log\\lambda_{kn} = \\log\\alpha_k +
  \\log\\mathcal{N}(w^h_n|\\mu^g_k,\\Sigma^g_k) - \\mathrm{logsumexp}_j(\\cdot)`.
- Novelty (Algorithm 1, "p(w|k) < T_nov for all k"): dimension-aware, the squared
  Mahalanobis distance against the chi-square quantile, see :mod:`kobo.services.skills.config`.
  A novel demonstration starts a component (eq. 2.9).
- M-step, eq. (2.6)-(2.8): :math:`s' = s + \\lambda`, :math:`\\gamma = \\lambda / s'`,
  :math:`\\mu' = \\mu + \\gamma(\\bar w - \\mu)` (the thesis' mean update, unchanged), and
  :math:`M' = M + \\lambda (\\bar w - \\mu)(\\bar w - \\mu')^T` (weighted Welford). Components
  with :math:`\\lambda_{kn} < 10^{-12}` only age.
- Merging, eq. (2.10)-(2.12), with the consolidating threshold :math:`T_{merge} s_i^\\beta`:
  the pooled statistics :math:`s = s_i + s_j`, :math:`\\mu = (s_i\\mu_i + s_j\\mu_j)/s`,
  :math:`M = M_i + M_j + \\frac{s_i s_j}{s}(\\mu_i - \\mu_j)(\\mu_i - \\mu_j)^T`: exactly the
  statistics one component would have had after absorbing both sets, and the prior counted
  once, so a merge changes nothing that later updates or age-out rely on.
- Aging out: components with :math:`v_k > v^{del}_{min}` and :math:`s_k < s_{min}` are removed.

Where this departs from the thesis, and why:

- Eq. (2.7)-(2.8) update a covariance :math:`C_k` recursively from :math:`\\Sigma_{init}`
  with the fast shift :math:`\\tilde\\gamma_k = \\gamma_k + e^{-s_k}\\lambda_{kn}`. That
  recursion mixes :math:`\\Sigma_{init}` in with a weight that depends on the order and the
  responsibilities of the early demonstrations, and rounding accumulates in the rank-one
  updates. Keeping :math:`M_k` instead makes the prior's weight explicit (:math:`\\nu_0`)
  and lets merging pool exactly; the mean and :math:`\\alpha_k` are the thesis' own. With
  :math:`\\nu_0 = 1` and no fast shift, the recursion of eq. (2.7) gives nearly the same
  estimate (:math:`\\Sigma_{init}` weighted as one demonstration).
- Eq. (2.12) as printed reduces to :math:`(s_i^2\\Sigma_i + s_j^2\\Sigma_j)/(s_i+s_j)^2`
  (its outer-product term equals :math:`\\mu_{ij}\\mu_{ij}^T`), which shrinks the merged
  covariance; the pooled scatter above is the moment-matched merge it is meant to be.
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

__all__ = ["Component", "IncrementalMixture", "LearnResult", "pooled_statistics"]

Array = npt.NDArray[np.float64]
_SKIP_RESPONSIBILITY = 1e-12
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class Component:
    """One skill: mean ``(Q,)``, scatter ``(Q, Q)``, support, age, its expert and gate."""

    id: int
    mean: Array
    scatter: Array  # M_k, the responsibility-weighted scatter about the mean
    support: float
    age: int
    expert: Gaussian  # N(mean, Sigma_k) with Sigma_k from the module docstring
    gating: Gaussian  # on the human weights: the leading (P,) block of the expert
    demo_ids: tuple[str, ...] = ()
    duration_s: float = 0.0  # responsibility-weighted mean duration of the demonstrations
    timing: Array = field(default_factory=lambda: np.zeros(0))  # (L,) weighted mean profile


@dataclass(frozen=True)
class LearnResult:
    """What one call of :meth:`IncrementalMixture.learn` did."""

    kind: str  # "new" or "update"
    component_id: int  # the new component, or the one with the largest responsibility
    responsibilities: tuple[float, ...] = ()  # (K,) before the update (empty for "new")
    merged: tuple[tuple[int, int], ...] = ()  # (kept id, absorbed id)
    removed: tuple[int, ...] = ()
    min_mahalanobis_sq: float = math.inf  # smallest d^2 over the components before learning


def pooled_statistics(weights: npt.ArrayLike) -> tuple[Array, Array, float]:
    """Mean ``(Q,)``, scatter ``(Q, Q)`` and count of samples ``(n, Q)`` (unit weights)."""
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    mean = w.mean(axis=0)
    e = w - mean
    return mean, e.T @ e, float(w.shape[0])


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

    def covariance(self, scatter: npt.ArrayLike, support: float) -> Array:
        """:math:`\\Sigma_k` without the floor: the prior-weighted estimate (module doc)."""
        nu0 = self.config.prior_weight
        out: Array = (nu0 * np.diag(self._init) + np.asarray(scatter)) / (
            nu0 + max(support - 1.0, 0.0)
        )
        return out

    def _expert(self, mean: Array, cov: Array) -> Gaussian:
        full = cov + np.diag(self._floor)
        try:
            chol = robust_cholesky(full)
        except ValueError:
            # Rounding in the rank-one updates: lift the spectrum to the floor.
            chol = robust_cholesky(psd_floor(cov, float(self._floor.min())) + np.diag(self._floor))
        return Gaussian(mean, chol)

    def make_component(
        self,
        id: int,
        mean: npt.ArrayLike,
        scatter: npt.ArrayLike,
        support: float,
        age: int,
        demo_ids: Sequence[str] = (),
        duration_s: float = 0.0,
        timing: npt.ArrayLike = (),
    ) -> Component:
        m = np.array(mean, dtype=np.float64)
        c = np.array(scatter, dtype=np.float64)
        if m.shape != (self.n_total,) or c.shape != (self.n_total, self.n_total):
            raise ValueError(f"component must have mean ({self.n_total},) and square scatter")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(c))) or not support > 0.0:
            raise ValueError("component statistics must be finite with a positive support")
        c = 0.5 * (c + c.T)
        m.setflags(write=False)
        c.setflags(write=False)
        expert = self._expert(m, self.covariance(c, support))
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
            np.array(timing, dtype=np.float64).reshape(-1),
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
        self,
        w_bar: npt.ArrayLike,
        demo_id: str = "",
        duration_s: float = 0.0,
        timing: npt.ArrayLike = (),
    ) -> LearnResult:
        """Integrate one demonstration's stacked weights ``(Q,)`` (Algorithm 1).

        ``duration_s`` and ``timing`` (its timing profile, see ``library.py``) are averaged
        with the same weights as the mean.
        """
        w = np.asarray(w_bar, dtype=np.float64)
        tau = np.asarray(timing, dtype=np.float64).reshape(-1)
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
                np.zeros((self.n_total, self.n_total)),
                1.0,
                1,
                (demo_id,) if demo_id else (),
                duration_s,
                tau,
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
                self._update(
                    comp, w, float(lk), demo_id if comp.id == best else None, duration_s, tau
                )
            )
        self.components = updated
        merged = self._merge_all()
        removed = self._age_out()
        return LearnResult("update", best, tuple(float(x) for x in lam), merged, removed, min_d2)

    def _update(
        self,
        comp: Component,
        w: Array,
        lam: float,
        demo_id: str | None,
        duration_s: float,
        timing: Array,
    ) -> Component:
        """Eq. (2.6)-(2.8) for one component, on its sufficient statistics."""
        age = comp.age + 1
        ids = comp.demo_ids + ((demo_id,) if demo_id else ())
        if lam < _SKIP_RESPONSIBILITY:
            return replace(comp, age=age, demo_ids=ids)
        support = comp.support + lam
        gamma = lam / support
        mean = comp.mean + gamma * (w - comp.mean)
        scatter = comp.scatter + lam * np.outer(w - comp.mean, w - mean)
        duration = comp.duration_s + gamma * (duration_s - comp.duration_s)
        tau = comp.timing + gamma * (timing - comp.timing) if timing.size else comp.timing
        return self.make_component(comp.id, mean, scatter, support, age, ids, duration, tau)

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
        d = a.mean - b.mean
        scatter = a.scatter + b.scatter + (a.support * b.support / s) * np.outer(d, d)
        # Durations are support-weighted means too: pool them with the same weights.
        duration = (a.support * a.duration_s + b.support * b.duration_s) / s
        tau = (
            (a.support * a.timing + b.support * b.timing) / s
            if a.timing.shape == b.timing.shape
            else a.timing
        )
        return self.make_component(
            a.id, mean, scatter, s, max(a.age, b.age), a.demo_ids + b.demo_ids, duration, tau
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
