"""The skill library: normalisation -> weights -> incremental mixture -> run-time decisions.

A :class:`SkillLibrary` owns a :class:`~kobo.services.skills.mixture.IncrementalMixture`, the
personal workspaces per subject (eq. 2.15) and the column names fixed by its first
demonstration. Pipeline of one demonstration (Algorithm 1): normalise the human part
(eq. 2.15; robot joints stay in radians), assign phases (time fraction, or arc-length
fraction for the equidistant spatial re-sampling of 2.3.1), ridge-regress the stacked
weights :math:`\\bar w = [w_h; w_r]` (eq. 2.3-2.4), learn.

Phase of a partial observation (arc-length mode): the phase end is the fraction of the
component's path the hand has covered, so each component's candidates are 3, spread
``phase_window`` (relative) either side of (observed dead-banded path length) / (the
component's whole path length), rather than the whole grid on :math:`[z_{min}, 1]`: 3 K
factorisations instead of 7 K, which are most of a decision's cost (chosen on the tuning
seeds, see ``config.py``: as accurate as the grid at observed fractions 0.5 and 0.8).
Both lengths are measured alike, on the path the phase reads: the whole path's is the mean
over the component's demonstrations (``Component.path_length_nu``, averaged with the
weights' responsibilities). Marker noise adds length that a smooth path lacks: the
component's mean path, which stood in before, was 0.5-0.65 x its demonstrations' raw
length on a held-out generator (6 mm noise at 60 Hz), which put every window's centre near
twice the true phase and made conditioning on half a motion worse than the prior.

The phase's path: the arc length that gives each sample its phase (and the lengths above)
is read off the human path smoothed by a centred moving mean (``phase_smoothing_s``,
0.1 s); the gate and the experts still fit the raw samples' values at those phases. On raw
samples white noise adds arc length at every sample, so a slow motion (more samples) had
its phase nearer its time fraction than a fast one along the same path, and the gate saw
the person's speed as a difference of shape (a wrong answer and a false split on the
lift-and-place generator's tuning seeds; figures in ``config.py``).

Timing: the robot weights use the time phase while the gate (in arc-length mode) is blind
to speed, so each component also keeps statistics of the demonstrations' timing, with the
same responsibilities as its weights: the mean ``(L + 1,)`` and scatter of
:math:`x = [\\log D, \\log t_1, \\log(t_2 - t_1), \\dots, \\log(t_L - t_1)]`, the duration
of the whole demonstration, the time at which the human progress first reached the first
level :math:`\\ell_1 = 0.1` and the intervals from then to the other levels
:math:`\\ell \\in \\{0.2, \\dots, 1\\}` (:func:`log_times`). Like the weights, they have a
conjugate prior (:math:`\\nu_0` pseudo-demonstrations, ``prior_weight``) whose scatter says
"a demonstration is the mean one played faster or slower":
:math:`\\Psi = \\sigma_s^2 \\mathbf{1}\\mathbf{1}^T + \\sigma_n^2 I` (``timing_speed_log_std``,
``timing_noise_log_std``). At run time the duration of the whole motion and the time of its
onset are the conditional means given the intervals the observation showed
(:func:`estimate_timing`, eq. 2.14 applied to timing): with one demonstration this is
close to the proportional rule (the robot as much faster as the person), with more it is
what the demonstrations show (a robot whose speed is bounded, say, takes as long whatever
the person's speed). The levels are read off the human path smoothed by a centred moving
mean (``timing_smoothing_s``, 0.1 s): on raw samples, white marker noise (6 mm at 60 Hz on
a held-out generator) moved the times the dead-banded arc length reached a level enough to
put the estimated duration off by 6-10 % and the response's timing error above its spatial
one (robot error / prior at full observation 0.66-0.87 with the estimated timing, 0.40-0.53
with the true one). Their arc length also counts how far the hand has got within the dead
band's steps (``timing_within_step``, :func:`~kobo.common.promp.arclength`): read at the
sample that completed each step, a level's time moved with where the steps fell, which one
resting sample more or less before a motion changes. Intervals do not depend on where the
observation starts, so a segmenter that sees a slow start late (the first 10 % of a
minimum-jerk reach's time covers 1 % of its path) does not delay or shorten the response.
The evaluation uses the same estimate.

The workspace (eq. 2.15) must be known before learning: every hyperparameter lives in
normalised units, and raw metres would merge every skill into one component. ``learn``
refuses without one (one line saying what to call); :meth:`SkillLibrary.fit` derives it
from the bounding box of the demonstrations it is given.

Persistence: msgspec MessagePack of :class:`LibraryFile` (arrays as raw bytes, never
pickle), written atomically with :func:`kobo.common.persist.atomic_write_bytes`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.errors import KoboError
from kobo.common.formats import Demonstration
from kobo.common.messages import NDArray
from kobo.common.persist import atomic_write_bytes
from kobo.common.promp import (
    GrowingArclength,
    ProMP,
    RBFBasis,
    arclength,
    arclength_progress,
    moving_mean,
    phase_from_times,
    ridge_weights,
)
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.decision import Decision, ExpertCache, GateCache, decide
from kobo.services.skills.mixture import Absorbed, Component, IncrementalMixture, LearnResult
from kobo.services.skills.normalize import Workspace, normalise

__all__ = ["LibraryError", "LibraryFile", "SkillLibrary"]

Array = npt.NDArray[np.float64]
FORMAT = "kobo-skill-library@2"  # @2: sufficient statistics (scatter), timing
TIMING_LEVELS = np.linspace(0.1, 1.0, 10)  # human progress levels of the timing profile
_TIMING_TOP = 0.8  # highest level used to estimate the timing (estimate_timing)
_LEVELS = tuple(TIMING_LEVELS.tolist())  # for bisect (numpy's per-call cost dominates)
_LEVELS_BELOW = TIMING_LEVELS - 1e-9  # a level counts as reached within rounding
_LEVELS_BELOW.setflags(write=False)


@dataclass(frozen=True)
class _Timing:
    """A component's timing model for :func:`estimate_timing` (computed once per change)."""

    mean: Array  # (L + 1,)
    cov: Array  # (L + 1, L + 1)
    gains: tuple[Array, ...]  # timing_gains(cov), () without a timing model
    duration_s: float


class LibraryError(KoboError, ValueError):
    """A library file that cannot be read, or data that does not fit the library."""


class ComponentRecord(msgspec.Struct, frozen=True, kw_only=True):
    id: int
    mean: NDArray  # (Q,)
    scatter: NDArray  # (Q, Q)
    gate_mean: NDArray  # (P,)
    gate_scatter: NDArray  # (P, P)
    support: float
    age: int
    demo_ids: tuple[str, ...] = ()
    duration_s: float = 0.0
    timing: tuple[float, ...] = ()  # mean of [log D, log t_l at TIMING_LEVELS]
    timing_scatter: NDArray | None = None  # (L + 1, L + 1)
    path_length_nu: float = 0.0  # mean arc length of its demonstrations (0: not known)


class AbsorbedRecord(msgspec.Struct, frozen=True, kw_only=True):
    """One remembered demonstration (``mixture.Absorbed``), for consolidation."""

    demo_id: str
    weights: NDArray  # (Q,)
    gate: NDArray  # (P,)
    timing: tuple[float, ...]
    duration_s: float
    component_id: int
    path_length_nu: float = 0.0


class WorkspaceRecord(msgspec.Struct, frozen=True, kw_only=True):
    lower: tuple[float, ...]
    upper: tuple[float, ...]


class LibraryFile(msgspec.Struct, frozen=True, kw_only=True):
    format: str
    config: LibraryConfig
    human_columns: tuple[str, ...]
    robot_columns: tuple[str, ...]
    workspaces: dict[str, WorkspaceRecord]
    components: list[ComponentRecord]
    next_id: int
    demonstrations: int
    log_sequence: int = 0  # last demonstration-log sequence number this file includes
    # The absorbed demonstrations (consolidation, mixture.py); a file written without them
    # (consolidatable False) keeps its components as they are.
    memory: list[AbsorbedRecord] = []
    consolidatable: bool = False


class SkillLibrary:
    """Incrementally learned library of Interaction ProMPs with its gating model."""

    def __init__(self, config: LibraryConfig | None = None) -> None:
        self.config = config or LibraryConfig()
        self.basis = RBFBasis(self.config.n_basis, self.config.basis_width)
        self.human_columns: tuple[str, ...] = ()
        self.robot_columns: tuple[str, ...] = ()
        self.workspaces: dict[str, Workspace] = {}
        self.mixture: IncrementalMixture | None = None
        self.log_sequence = 0  # last record of the service's demonstration log learned
        self._cache: tuple[GateCache, ExpertCache, Array, tuple[Array, Array] | None] | None = None
        self._timings: dict[int, _Timing] | None = None
        self._keep: dict[int, npt.NDArray[np.intp]] = {}  # sub-sample indices per length
        self._grid = np.linspace(self.config.phase_grid_min, 1.0, self.config.phase_grid_size)
        # The observed motion's arc length, extended sample by sample as it grows (decide).
        step = self.config.arclength_min_step_nu
        self._arclength = GrowingArclength(step) if step > 0.0 else None
        self._timing_arclength = (  # the smoothed path's (timing_progress)
            GrowingArclength(step, within_step=self.config.timing_within_step)
            if step > 0.0
            else None
        )

    # --- shape ---------------------------------------------------------------------------
    @property
    def n_human(self) -> int:
        return len(self.human_columns)

    @property
    def n_robot(self) -> int:
        return len(self.robot_columns)

    @property
    def components(self) -> int:
        return 0 if self.mixture is None else len(self.mixture.components)

    @property
    def demonstrations(self) -> int:
        return 0 if self.mixture is None else self.mixture.demonstrations

    def set_workspace(self, subject: str, workspace: Workspace) -> None:
        """Workspace (eq. 2.15) of ``subject``; ``""`` is the default for everyone else."""
        self.workspaces[subject] = workspace

    @classmethod
    def fit(
        cls, demos: Sequence[Demonstration], config: LibraryConfig | None = None
    ) -> SkillLibrary:
        """Learn ``demos`` in order; without a workspace, the demonstrations' bounding box
        (all subjects together) stands in for a calibration recording."""
        lib = cls(config)
        if demos:
            lib.set_workspace("", bounding_workspace(demos))
        for d in demos:
            lib.learn(d)
        return lib

    def workspace_for(self, subject: str) -> Workspace | None:
        """The subject's workspace, else the default one (subject ``""``), else None."""
        return self.workspaces.get(subject, self.workspaces.get(""))

    # --- features ------------------------------------------------------------------------
    def normalise_human(
        self, human: npt.ArrayLike, subject: str, *, start_relative: bool | None = None
    ) -> Array:
        """Eq. (2.15) with the subject's workspace; shape ``(T, Dh)``."""
        return normalise(
            human,
            self.workspace_for(subject),
            scale=self.config.normalised_range,
            start_relative=self.config.start_relative if start_relative is None else start_relative,
        )

    def progress(self, times_s: npt.ArrayLike, human_norm: Array) -> Array:
        """Human progress ``(T,)`` in [0, 1]: time fraction or (dead-banded) arc-length fraction."""
        if self.config.phase_mode == "arclength":
            path = self.phase_path(times_s, human_norm)
            return arclength_progress(path, self.config.arclength_min_step_nu)
        return phase_from_times(times_s)

    def phase_path(self, times_s: npt.ArrayLike, human_norm: Array) -> Array:
        """The human path ``(T, Dh)`` whose arc length gives the phase and the path lengths:
        smoothed over ``phase_smoothing_s`` (module doc)."""
        return moving_mean(human_norm, times_s, self.config.phase_smoothing_s)

    def features(self, demo: Demonstration) -> tuple[Array, Array]:
        """Expert weights :math:`[w_h; w_r]` ``(Q,)`` and gate weights ``(P,)`` of a complete
        demonstration: the gate's human weights are start-relative (eq. 2.15), the
        expert's are not (module doc of :mod:`kobo.services.skills.mixture`)."""
        self.check_columns(demo)
        self._check_workspace(demo.subject)
        human = self.normalise_human(demo.human, demo.subject)
        phi_h = self.basis(self.progress(demo.times_s, human))
        w_g = ridge_weights(phi_h, human, self.config.ridge)
        if self.config.start_relative:
            absolute = self.normalise_human(demo.human, demo.subject, start_relative=False)
            w_h = ridge_weights(phi_h, absolute, self.config.ridge)
        else:
            w_h = w_g
        if self.n_robot == 0:
            return w_h, w_g
        if demo.robot is None:
            raise LibraryError(f"{demo.demo_id}: the library needs robot data")
        phi_r = self.basis(phase_from_times(demo.times_s))  # robot: always the time phase
        w_r = ridge_weights(phi_r, demo.robot, self.config.ridge)
        return np.concatenate([w_h, w_r]), w_g

    def weights_of(self, demo: Demonstration) -> Array:
        """Stacked expert weights :math:`[w_h; w_r]` ``(Q,)`` of a complete demonstration."""
        return self.features(demo)[0]

    def timing_covariance(self, scatter: npt.ArrayLike, support: float) -> Array:
        """Covariance ``(L + 1, L + 1)`` of a component's log times: the prior-weighted
        estimate of :mod:`kobo.services.skills.mixture` with the timing prior (module doc)."""
        nu0 = self.config.prior_weight
        m = np.asarray(scatter, dtype=np.float64)
        psi = timing_prior(self.config.timing_speed_log_std, self.config.timing_noise_log_std)
        if m.shape != psi.shape:
            m = np.zeros_like(psi)
        out: Array = (nu0 * psi + m) / (nu0 + max(support - 1.0, 0.0))
        return out

    def timing_of(self, demo: Demonstration) -> Array:
        """Log times ``(L + 1,)``: the duration, then the times at which the human progress
        first reached each of TIMING_LEVELS (module doc)."""
        human = self.normalise_human(demo.human, demo.subject)
        return log_times(demo.times_s, self.timing_progress(demo.times_s, human))

    def timing_progress(
        self, times_s: npt.ArrayLike, human_norm: Array, growing: bool = False
    ) -> Array:
        """Human progress ``(T,)`` for the timing statistics: :meth:`progress` of the path
        smoothed over ``timing_smoothing_s`` in arc-length mode (module doc). ``growing``:
        the observation of :meth:`decide`, whose arc length is extended as it grows."""
        if self.config.phase_mode != "arclength":
            return self.progress(times_s, human_norm)
        smooth = moving_mean(human_norm, times_s, self.config.timing_smoothing_s)
        if not (growing and self._timing_arclength is not None):
            step, within = self.config.arclength_min_step_nu, self.config.timing_within_step
            return arclength_progress(smooth, step, within_step=within)
        return _fraction(self._timing_arclength(smooth))

    def _check_workspace(self, subject: str) -> None:
        if self.workspace_for(subject) is None:
            raise LibraryError(
                f"no workspace for subject {subject!r}: call library.set_workspace({subject!r}, "
                "Workspace.from_recording(calibration)) or set_workspace('', Workspace(lower, "
                "upper)) first, or use SkillLibrary.fit(demos), which derives it from the data"
            )

    def check_columns(self, demo: Demonstration) -> None:
        """Raise :class:`LibraryError` when ``demo`` does not fit the library's columns."""
        if self.mixture is None and not self.human_columns:
            return
        if demo.human_columns != self.human_columns or demo.robot_columns != self.robot_columns:
            raise LibraryError(
                f"{demo.demo_id}: columns h_{demo.human_columns} r_{demo.robot_columns} do not "
                f"match the library's h_{self.human_columns} r_{self.robot_columns}"
            )

    # --- learning ------------------------------------------------------------------------
    def path_length_of(self, demo: Demonstration) -> float:
        """The (dead-banded) arc length of the demonstration's normalised human path, as an
        observation's is measured (arc-length mode; 0 in time mode, where it is not used)."""
        if self.config.phase_mode != "arclength":
            return 0.0
        human = self.phase_path(demo.times_s, self.normalise_human(demo.human, demo.subject))
        return float(arclength(human, self.config.arclength_min_step_nu)[-1])

    def learn(self, demo: Demonstration) -> LearnResult:
        """Algorithm 1 for one demonstration (labels are never seen)."""
        self._check_workspace(demo.subject)
        if self.mixture is None:
            self.human_columns = demo.human_columns
            self.robot_columns = demo.robot_columns if demo.robot is not None else ()
            n = self.config.n_basis
            self.mixture = IncrementalMixture(
                self.config, self.n_human * n, (self.n_human + self.n_robot) * n
            )
        w, w_g = self.features(demo)
        duration = float(demo.times_s[-1] - demo.times_s[0])
        result = self.mixture.learn(
            w,
            demo.demo_id,
            duration,
            self.timing_of(demo),
            gate=w_g,
            path_length_nu=self.path_length_of(demo),
        )
        self._cache = self._timings = None
        return result

    # --- run time ------------------------------------------------------------------------
    def _decision_cache(
        self,
    ) -> tuple[GateCache, ExpertCache, Array, tuple[Array, Array] | None]:
        """Everything per component that a decision needs, computed once per change: the
        gate, the experts, the (dead-banded) arc length of each gate mean path ``(K,)`` and,
        with ``gate_start_term``, the components' starts (:meth:`_starts`)."""
        if self._cache is None:
            assert self.mixture is not None
            comps = self.mixture.components
            p, q, k = self.mixture.n_gate, self.mixture.n_total, len(comps)
            ids = tuple(c.id for c in comps)
            log_alphas = np.log(self.mixture.alphas) if comps else np.zeros(0)
            means = np.array([c.gating.mean for c in comps]).reshape(k, p)
            if self.config.gate_predictive and comps:
                # The Student-t posterior predictive of each gate (mixture.py).
                if self.config.gate_covariance == "shared":
                    shared, count = self.mixture.shared_gate_covariance()
                    preds = [self.mixture.gate_predictive_shared(c, shared, count) for c in comps]
                else:
                    pool = self.mixture.pooled_gate_covariance()
                    preds = [self.mixture.gate_predictive(c, pool) for c in comps]
                chols = np.array([chol for chol, _ in preds]).reshape(k, p, p)
                dofs = np.array([dof for _, dof in preds])
                gate = GateCache.build(means, chols, log_alphas, ids, dofs)
            else:
                chols = np.array([c.gating.chol for c in comps]).reshape(k, p, p)
                gate = GateCache.build(means, chols, log_alphas, ids)
            responses = [self.mixture.response_expert(c) for c in comps]
            experts = ExpertCache.build(
                np.array([e.mean for e in responses]).reshape(k, q),
                np.array([e.chol for e in responses]).reshape(k, q, q),
                self.n_human,
                self.basis,
                self.config.trajectory_samples,
                ids,
            )
            starts = self._starts(comps) if self.config.gate_start_term else None
            self._cache = (gate, experts, self._path_lengths(comps, gate.means), starts)
        return self._cache

    def _starts(self, comps: Sequence[Component]) -> tuple[Array, Array] | None:
        """Each component's start point ``(K, Dh)`` (its expert's mean human path at phase
        0, where it really is) and the precision ``(Dh, Dh)`` of a motion's first sample
        about it: the pooled within-skill expert covariance (floor included) at phase 0.
        None without components."""
        assert self.mixture is not None
        if not comps:
            return None
        n, dh = self.basis.n_basis, self.n_human
        at_start = np.kron(np.eye(dh), self.basis(np.zeros(1)))  # (Dh, P): H at phase 0
        means: Array = np.array([at_start @ c.expert.mean[: dh * n] for c in comps])
        pooled = self.mixture.pooled_expert()[: dh * n, : dh * n]  # leading block's factor
        spread = at_start @ pooled
        precision = np.asarray(np.linalg.inv(spread @ spread.T), np.float64)
        return means, precision

    def _path_lengths(self, comps: Sequence[Component], gate_means: Array) -> Array:
        """The whole human path's arc length ``(K,)`` of each component, as an observation's
        is measured: the mean over its demonstrations (noisy samples and all, module doc).
        A component without it (a file written before it was kept) falls back to its mean
        path's (gate weights ``(K, P)``, a dense phase grid, the same dead band)."""
        n = self.basis.n_basis
        phi = self.basis(np.linspace(0.0, 1.0, 200))  # (S, N)
        out = np.zeros(gate_means.shape[0])
        for k, (c, w) in enumerate(zip(comps, gate_means, strict=True)):
            if c.path_length_nu > 0.0:
                out[k] = c.path_length_nu
                continue
            path = phi @ w.reshape(self.n_human, n).T  # (S, Dh)
            out[k] = arclength(path, self.config.arclength_min_step_nu)[-1]
        return out

    def _phase_candidates(self, observed_nu: float, lengths: Array) -> Array:
        """Candidate phase ends ``(3, K)`` around ``observed / length`` per component."""
        lo_z, w = self.config.phase_grid_min, self.config.phase_window
        centre = np.minimum(np.maximum(observed_nu / np.maximum(lengths, 1e-9), lo_z), 1.0)
        out: Array = np.empty((3, centre.size))
        lo, mid, hi = out
        np.maximum(lo_z, centre * (1.0 - w), out=lo)
        np.minimum(1.0, centre * (1.0 + w), out=hi)
        np.add(lo, hi, out=mid)
        mid *= 0.5
        return out

    def _timing_cache(self) -> dict[int, _Timing]:
        """Per component: log-time mean, covariance, its gains and the mean duration, once
        per change."""
        if self._timings is None:
            assert self.mixture is not None
            self._timings = {}
            for c in self.mixture.components:
                cov = self.timing_covariance(c.timing_scatter, c.support)
                gains = timing_gains(cov) if c.timing.size == TIMING_LEVELS.size + 1 else ()
                self._timings[c.id] = _Timing(c.timing, cov, gains, c.duration_s)
        return self._timings

    def expert(self, component_id: int) -> ProMP:
        """The Interaction ProMP of a component (expert coordinates) as :meth:`decide`
        conditions it, eq. (2.14): the response's covariance
        (:meth:`~kobo.services.skills.mixture.IncrementalMixture.response_expert`)."""
        assert self.mixture is not None
        comp = self.mixture.component(component_id)
        return ProMP(self.basis, self.n_human + self.n_robot, self.mixture.response_expert(comp))

    def decide(
        self,
        times_s: npt.ArrayLike,
        human: npt.ArrayLike,
        subject: str = "",
        *,
        component_id: int | None = None,
        complete: bool = False,
    ) -> Decision:
        """Eq. (2.13)-(2.14) for an observed (partial) human motion ``(T, Dh)`` from its start.

        The observation is normalised like the demonstrations (its first sample is the
        motion start), sub-sampled to ``max_observation_samples`` and scored over the
        phase-end grid; the robot trajectory spans the whole motion, phase 0..1, and
        ``duration_s`` is the estimated duration of the whole motion (module doc).
        ``complete``: the observation is the whole motion (it was seen to end), so its
        phase end is 1 and is not estimated. ``component_id`` skips the gate: that
        component is conditioned whatever the evidence (baselines that know the label).
        """
        t = np.asarray(times_s, dtype=np.float64)
        h = np.asarray(human, dtype=np.float64)
        if self.mixture is None:
            raise LibraryError("the library is empty")
        if h.ndim != 2 or h.shape[1] != self.n_human or t.shape != (h.shape[0],):
            raise LibraryError(f"observation must be (T, {self.n_human}) with times (T,)")
        if t.size < 2:
            raise LibraryError("an observation needs at least 2 samples")
        # The experts' coordinates (eq. 2.15 without the start term) and the gate's.
        absolute = self.normalise_human(h, subject, start_relative=False)
        norm = absolute - absolute[:1] if self.config.start_relative else absolute
        timing_u: Array | None = None  # the timing's progress, when it reads the same path
        if self.config.phase_mode == "arclength":
            path = self.phase_path(t, norm)
            if self._arclength is None:
                cum = arclength(path, self.config.arclength_min_step_nu)
            elif self.config.timing_smoothing_s == self.config.phase_smoothing_s:
                # The timing smooths the path alike (the default): one walk gives both.
                within = self.config.timing_within_step
                cum, cum_within = self._arclength.lengths(path, within_step=within)
                timing_u = _fraction(cum if cum_within is None else cum_within)
            else:
                cum = self._arclength(path)
            u = _fraction(cum)
        else:
            u = phase_from_times(t)
        # Evenly spread samples; with at least one sample per step the rounded indices are
        # distinct.
        keep = self._keep.get(t.size)
        if keep is None:  # the same few lengths recur as an observation grows: cache them
            keep = np.round(
                np.linspace(0, t.size - 1, min(t.size, self.config.max_observation_samples))
            ).astype(np.intp)
            if len(self._keep) < 4096:
                self._keep[t.size] = keep
        cache, experts, lengths, starts = self._decision_cache()
        if component_id is not None:
            k = cache.ids.index(component_id)
            cache, lengths = cache.select(k, 0.0), lengths[k : k + 1]
        if complete:
            grid = np.ones(1)
        elif self.config.phase_mode == "arclength" and self.config.phase_window > 0.0:
            grid = self._phase_candidates(float(cum[-1]), lengths)
        else:
            grid = self._grid
        obs = norm[keep]
        dec = decide(
            cache,
            experts,
            self.basis,
            self.n_human,
            u[keep],
            obs,
            self.config.observation_noise_var_nu2,
            grid,
            self.config.runtime_novelty_p,
            expert_values=absolute[keep],
            force=component_id is not None,
            ambiguity_log_odds=self.config.ambiguity_log_odds,
            gate_noise_var=self.config.gate_observation_noise_var_nu2 or None,
            start_term=starts if component_id is None else None,
        )
        elapsed = float(t[-1] - t[0])
        onset = 0.0
        if self.config.phase_mode == "time":
            duration = elapsed / max(dec.phase_end, 1e-6)
        elif dec.component_id >= 0:
            tm = self._timing_cache()[dec.component_id]
            duration, onset = estimate_timing(
                tm.mean,
                tm.cov,
                dec.phase_end,
                t,
                self.timing_progress(t, norm, growing=True) if timing_u is None else timing_u,
                fallback_s=tm.duration_s,
                complete=complete,
                gains=tm.gains or None,
            )
        else:
            duration = 0.0
        # Positional construction: dataclasses.replace costs as much as the timing estimate.
        return Decision(
            dec.state,
            dec.component_id,
            dec.responsibilities,
            dec.log_evidence,
            dec.mahalanobis_sq,
            dec.threshold,
            dec.phase_end,
            dec.observed_samples,
            dec.component_ids,
            dec.trajectory_phase,
            dec.robot_trajectory,
            dec.robot_prior,
            duration,
            onset,
        )

    # --- persistence ---------------------------------------------------------------------
    def to_file(self) -> LibraryFile:
        comps = [] if self.mixture is None else self.mixture.components
        return LibraryFile(
            format=FORMAT,
            config=self.config,
            human_columns=self.human_columns,
            robot_columns=self.robot_columns,
            workspaces={
                k: WorkspaceRecord(lower=w.lower, upper=w.upper) for k, w in self.workspaces.items()
            },
            components=[
                ComponentRecord(
                    id=c.id,
                    mean=NDArray.of(c.mean),
                    scatter=NDArray.of(c.scatter),
                    gate_mean=NDArray.of(c.gate_mean),
                    gate_scatter=NDArray.of(c.gate_scatter),
                    support=c.support,
                    age=c.age,
                    demo_ids=c.demo_ids,
                    duration_s=c.duration_s,
                    timing=tuple(float(x) for x in c.timing),
                    timing_scatter=NDArray.of(c.timing_scatter),
                    path_length_nu=c.path_length_nu,
                )
                for c in comps
            ],
            next_id=0 if self.mixture is None else self.mixture.next_id,
            demonstrations=self.demonstrations,
            log_sequence=self.log_sequence,
            memory=[]
            if self.mixture is None
            else [
                AbsorbedRecord(
                    demo_id=a.demo_id,
                    weights=NDArray.of(a.weights),
                    gate=NDArray.of(a.gate),
                    timing=tuple(float(x) for x in a.timing),
                    duration_s=a.duration_s,
                    component_id=a.component_id,
                    path_length_nu=a.path_length_nu,
                )
                for a in self.mixture.memory
            ],
            consolidatable=self.mixture is None or self.mixture.consolidatable,
        )

    def to_bytes(self) -> bytes:
        return msgspec.msgpack.encode(self.to_file())

    def save(self, path: Path | str) -> None:
        """Atomic: a reader sees the previous file or this one, never half of it."""
        atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, source: str = "library") -> SkillLibrary:
        try:
            head = msgspec.msgpack.decode(data, type=_Header)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise LibraryError(f"{source}: not a skill library file ({exc})") from exc
        if head.format != FORMAT:
            raise LibraryError(
                f"{source}: unsupported format {head.format!r} (this version reads {FORMAT}; "
                "learn the demonstrations again)"
            )
        try:
            record = msgspec.msgpack.decode(data, type=LibraryFile)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise LibraryError(f"{source}: not a skill library file ({exc})") from exc
        config = record.config
        # A file learned before the timing or the phase read a smoothed path, or the timing
        # counted within steps: its statistics and weights are of what it read then.
        legacy: dict[str, float | bool] = {
            k: 0.0 for k in ("timing_smoothing_s", "phase_smoothing_s") if k not in head.config
        }
        if "timing_within_step" not in head.config:
            legacy["timing_within_step"] = False
        if legacy:
            config = msgspec.structs.replace(config, **legacy)
        lib = cls(config)
        lib.human_columns = record.human_columns
        lib.robot_columns = record.robot_columns
        lib.log_sequence = record.log_sequence
        try:
            lib.workspaces = {k: Workspace(w.lower, w.upper) for k, w in record.workspaces.items()}
            if record.human_columns:
                n = config.n_basis
                mix = IncrementalMixture(config, lib.n_human * n, (lib.n_human + lib.n_robot) * n)
                mix.components = [
                    mix.make_component(
                        c.id,
                        c.mean.to_numpy(),
                        c.scatter.to_numpy(),
                        c.support,
                        c.age,
                        c.demo_ids,
                        c.duration_s,
                        c.timing,
                        c.gate_mean.to_numpy(),
                        c.gate_scatter.to_numpy(),
                        None if c.timing_scatter is None else c.timing_scatter.to_numpy(),
                        c.path_length_nu,
                    )
                    for c in record.components
                ]
                mix.next_id = record.next_id
                mix.demonstrations = record.demonstrations
                mix.consolidatable = record.consolidatable or not record.components
                ids = {c.id for c in mix.components}
                for a in record.memory:
                    w, g = a.weights.to_numpy(), a.gate.to_numpy()
                    tau = np.array(a.timing, dtype=np.float64)
                    if w.shape != (mix.n_total,) or g.shape != (mix.n_gate,):
                        raise ValueError("remembered demonstration of the wrong dimension")
                    if a.component_id not in ids or not (
                        np.all(np.isfinite(w)) and np.all(np.isfinite(g))
                    ):
                        raise ValueError("remembered demonstration not finite or unowned")
                    for x in (w, g, tau):
                        x.setflags(write=False)
                    if not (math.isfinite(a.path_length_nu) and a.path_length_nu >= 0.0):
                        raise ValueError("remembered path length not finite or negative")
                    mix.memory.append(
                        Absorbed(
                            a.demo_id, w, g, tau, a.duration_s, a.component_id, a.path_length_nu
                        )
                    )
                lib.mixture = mix
        except ValueError as exc:
            raise LibraryError(f"{source}: inconsistent library ({exc})") from exc
        return lib

    @classmethod
    def load(cls, path: Path | str) -> SkillLibrary:
        p = Path(path)
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise LibraryError(f"{p}: cannot read ({exc.strerror})") from exc
        return cls.from_bytes(data, str(p))

    def describe(self) -> list[dict[str, object]]:
        """One row per component: id, support, age, alpha, absorbed demonstrations."""
        if self.mixture is None:
            return []
        alphas = self.mixture.alphas
        return [
            {
                "id": c.id,
                "support": round(c.support, 3),
                "age": c.age,
                "alpha": round(float(a), 4),
                "demonstrations": len(c.demo_ids),
            }
            for c, a in zip(self.mixture.components, alphas, strict=True)
        ]


def _fraction(cum: Array) -> Array:
    """An arc length ``(T,)`` as the fraction of its end (evenly spread when it is 0)."""
    out: Array = cum / cum[-1] if cum[-1] > 0.0 else np.linspace(0.0, 1.0, cum.size)
    return out


def learn_all(library: SkillLibrary, demos: Sequence[Demonstration]) -> list[LearnResult]:
    """Learn demonstrations in the given order."""
    return [library.learn(d) for d in demos]


class _Header(msgspec.Struct):
    """What is read before the whole file: its format, and which config fields it has."""

    format: str
    config: dict[str, msgspec.Raw] = {}


def bounding_workspace(demos: Sequence[Demonstration]) -> Workspace:
    """The human samples' bounding box (all demonstrations), a stand-in for a calibration."""
    points = np.concatenate([np.asarray(d.human) for d in demos])
    lo, hi = points.min(axis=0), points.max(axis=0)
    if np.any(hi <= lo):
        raise LibraryError("the demonstrations do not span every dimension: set a workspace")
    return Workspace(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def log_times(times_s: npt.ArrayLike, progress: npt.ArrayLike) -> Array:
    """Timing features ``(L + 1,)`` of a demonstration (module doc): ``[log D, log t_1,
    log(t_2 - t_1), ..., log(t_L - t_1)]`` with :math:`t_l` the time from the start at
    which ``progress`` ``(T,)`` first reached level :math:`\\ell_l` of TIMING_LEVELS; times
    and intervals below one sample are lifted to one sample."""
    t = np.asarray(times_s, dtype=np.float64)
    u = np.asarray(progress, dtype=np.float64)
    span = float(t[-1] - t[0])
    step = max(span / max(t.size - 1, 1), 1e-6)
    idx = np.minimum(np.searchsorted(u, TIMING_LEVELS - 1e-9), t.size - 1)
    reached = t[idx] - t[0]
    first = max(float(reached[0]), step)
    out: Array = np.log(
        np.concatenate([[max(span, step), first], np.maximum(reached[1:] - reached[0], step)])
    )
    return out


def timing_prior(speed_log_std: float, noise_log_std: float) -> Array:
    """:math:`\\Psi = \\sigma_s^2 11^T + \\sigma_n^2 I`, ``(L + 1, L + 1)`` (module doc)."""
    n = TIMING_LEVELS.size + 1
    out: Array = speed_log_std**2 * np.ones((n, n)) + noise_log_std**2 * np.eye(n)
    return out


def timing_gain(timing_cov: npt.ArrayLike, levels: int) -> Array:
    """Gain ``(2, levels - 1)`` of eq. (2.14) on the timing Gaussian: from the intervals of
    the first ``levels`` levels to :math:`[\\log D, \\log t_1]` (:func:`estimate_timing`)."""
    cov = np.asarray(timing_cov, dtype=np.float64)
    obs = np.arange(2, levels + 1)
    out = np.linalg.solve(cov[np.ix_(obs, obs)], cov[obs, :2]).T
    return np.asarray(out, dtype=np.float64)


def timing_gains(timing_cov: npt.ArrayLike) -> tuple[Array, ...]:
    """:func:`timing_gain` for every number of levels ``0 .. L`` (empty below 2)."""
    n = TIMING_LEVELS.size
    return tuple(timing_gain(timing_cov, j) if j > 1 else np.zeros((2, 0)) for j in range(n + 1))


def estimate_timing(
    timing_mean: npt.ArrayLike,
    timing_cov: npt.ArrayLike,
    phase: float,
    times_s: npt.ArrayLike,
    progress: npt.ArrayLike,
    *,
    fallback_s: float = 0.0,
    complete: bool = False,
    gains: Sequence[Array] | None = None,
) -> tuple[float, float]:
    """Duration of the whole motion and the time of its onset, from an observation.

    ``timing_mean`` ``(L + 1,)`` and ``timing_cov`` ``(L + 1, L + 1)``: the component's
    Gaussian over :func:`log_times`; ``times_s`` ``(T,)`` and ``progress`` ``(T,)`` (within
    the observation, 0..1) the observation, ``phase`` the estimated progress of its last
    sample. Returns ``(D, onset)``: ``D`` never shorter than the person's motion since the
    onset (while it goes on, up to the last sample; once ``complete``, up to where the
    hand reached the end of its path: the rest after that says nothing about how long the
    robot takes), ``onset`` in seconds from the observation's first sample (negative when
    the motion began before it, as when the segmenter sees a slow start late). A
    ``complete`` observation uses every level.

    The observed features are the intervals :math:`t_l - t_1` between the first level and
    the others up to :math:`\\min(p, \\ell_{max})`, which do not depend on where the
    observation starts; :math:`\\log D` and :math:`\\log t_1` are their conditional means
    (eq. 2.14 on the timing Gaussian), and the onset is the time the observation reached
    the first level minus :math:`t_1`. While the motion goes on, levels above
    :math:`\\ell_{max} = 0.8` are left out: when the hand slows into the goal, the last
    percent of the path is reached at very different times (marker noise in the dead band),
    and a phase estimate a little too high would read them off the wrong samples; once
    the motion is complete they are where the hand stopped, and they are used. Before the
    first level is reached, the prior mean duration and the observation's start.
    ``gains``: :func:`timing_gains` of ``timing_cov``, precomputed (the run time's cache).
    """
    t = np.asarray(times_s, dtype=np.float64)
    u = np.asarray(progress, dtype=np.float64)
    mu = np.asarray(timing_mean, dtype=np.float64)
    cov = np.asarray(timing_cov, dtype=np.float64)
    elapsed = float(t[-1] - t[0])
    if mu.size != TIMING_LEVELS.size + 1:
        return max(fallback_s, elapsed), 0.0
    top = 1.0 if complete else min(max(phase, 0.0), _TIMING_TOP)
    # TIMING_LEVELS ascend: the levels used are a leading run of them.
    used = bisect.bisect_right(_LEVELS, top + 1e-9)
    if used == 0:
        return max(float(np.exp(mu[0])), elapsed), 0.0
    # The progress is a cumulative fraction (non-decreasing): the first sample at or above
    # each level by bisection.
    idx = np.minimum(np.searchsorted(u * phase, _LEVELS_BELOW[:used]), t.size - 1)
    reached = t[idx] - t[0]
    step = max(elapsed / max(t.size - 1, 1), 1e-6)
    est = mu[:2]
    if used > 1:
        # Features [log D, log t_1, log(t_l - t_1) ...]: the observed ones are 2 .. used.
        gain = timing_gain(cov, used) if gains is None else gains[used]  # (2, used - 1)
        intervals = np.log(np.maximum(reached[1:] - reached[0], step))
        est = mu[:2] + gain @ (intervals - mu[2 : used + 1])
    duration, first = float(np.exp(est[0])), float(np.exp(est[1]))
    onset = float(reached[0]) - first
    # A demonstration lasts at least as long as the person's motion: until the last
    # sample while it goes on, until the hand reached the end of its path once it ended.
    seen = float(reached[-1]) if complete else elapsed
    return max(duration, seen - onset), onset
