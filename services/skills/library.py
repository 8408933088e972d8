"""The skill library: normalisation -> weights -> incremental mixture -> run-time decisions.

A :class:`SkillLibrary` owns a :class:`~kobo.services.skills.mixture.IncrementalMixture`, the
personal workspaces per subject (eq. 2.15) and the column names fixed by its first
demonstration. Pipeline of one demonstration (Algorithm 1): normalise the human part
(eq. 2.15; robot joints stay in radians), assign phases (time fraction, or arc-length
fraction for the equidistant spatial re-sampling of 2.3.1), ridge-regress the stacked
weights :math:`\\bar w = [w_h; w_r]` (eq. 2.3-2.4), learn.

Timing: the robot weights use the time phase while the gate (in arc-length mode) is blind
to speed, so each component also keeps the mean duration of its demonstrations and their
mean *timing profile* :math:`\\tau_k(\\ell)`, the time fraction at which the human progress
first reached the level :math:`\\ell \\in \\{0.1, \\dots, 1\\}`. At run time the duration of
the whole motion is estimated from the observation (the time it took to reach its phase
:math:`p`, divided by :math:`\\tau_k(p)`), blended with the component's mean duration with
weight :math:`p`; the evaluation uses the same estimate.

The workspace (eq. 2.15) must be known before learning: every hyperparameter lives in
normalised units, and raw metres would merge every skill into one component. ``learn``
refuses without one (one line saying what to call); :meth:`SkillLibrary.fit` derives it
from the bounding box of the demonstrations it is given.

Persistence: msgspec MessagePack of :class:`LibraryFile` (arrays as raw bytes, never
pickle), written atomically with :func:`kobo.common.persist.atomic_write_bytes`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.errors import KoboError
from kobo.common.formats import Demonstration
from kobo.common.messages import NDArray
from kobo.common.persist import atomic_write_bytes
from kobo.common.promp import ProMP, RBFBasis, arclength_progress, phase_from_times, ridge_weights
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.decision import Decision, GateCache, decide
from kobo.services.skills.mixture import IncrementalMixture, LearnResult
from kobo.services.skills.normalize import Workspace, normalise

__all__ = ["LibraryError", "LibraryFile", "SkillLibrary"]

Array = npt.NDArray[np.float64]
FORMAT = "kobo-skill-library@2"  # @2: sufficient statistics (scatter), timing
TIMING_LEVELS = np.linspace(0.1, 1.0, 10)  # human progress levels of the timing profile
_TIMING_TOP = 0.8  # highest level used to estimate a duration (estimate_duration)


class LibraryError(KoboError, ValueError):
    """A library file that cannot be read, or data that does not fit the library."""


class ComponentRecord(msgspec.Struct, frozen=True, kw_only=True):
    id: int
    mean: NDArray  # (Q,)
    scatter: NDArray  # (Q, Q)
    support: float
    age: int
    demo_ids: tuple[str, ...] = ()
    duration_s: float = 0.0
    timing: tuple[float, ...] = ()  # tau_k at TIMING_LEVELS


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
        self._cache: tuple[GateCache, dict[int, ProMP]] | None = None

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
    def normalise_human(self, human: npt.ArrayLike, subject: str) -> Array:
        """Eq. (2.15) with the subject's workspace; shape ``(T, Dh)``."""
        return normalise(
            human,
            self.workspace_for(subject),
            scale=self.config.normalised_range,
            start_relative=self.config.start_relative,
        )

    def progress(self, times_s: npt.ArrayLike, human_norm: Array) -> Array:
        """Human progress ``(T,)`` in [0, 1]: time fraction or (dead-banded) arc-length fraction."""
        if self.config.phase_mode == "arclength":
            return arclength_progress(human_norm, self.config.arclength_min_step_nu)
        return phase_from_times(times_s)

    def weights_of(self, demo: Demonstration) -> Array:
        """Stacked weights :math:`[w_h; w_r]` ``(Q,)`` of a complete demonstration."""
        self.check_columns(demo)
        self._check_workspace(demo.subject)
        human = self.normalise_human(demo.human, demo.subject)
        w_h = ridge_weights(
            self.basis(self.progress(demo.times_s, human)), human, self.config.ridge
        )
        if self.n_robot == 0:
            return w_h
        if demo.robot is None:
            raise LibraryError(f"{demo.demo_id}: the library needs robot data")
        phi_r = self.basis(phase_from_times(demo.times_s))  # robot: always the time phase
        w_r = ridge_weights(phi_r, demo.robot, self.config.ridge)
        return np.concatenate([w_h, w_r])

    def timing_of(self, demo: Demonstration) -> Array:
        """Timing profile ``(L,)``: time fraction at which the human progress reached each level."""
        human = self.normalise_human(demo.human, demo.subject)
        return timing_profile(demo.times_s, self.progress(demo.times_s, human))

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
        w = self.weights_of(demo)
        duration = float(demo.times_s[-1] - demo.times_s[0])
        result = self.mixture.learn(w, demo.demo_id, duration, self.timing_of(demo))
        self._cache = None
        return result

    # --- run time ------------------------------------------------------------------------
    def _decision_cache(self) -> tuple[GateCache, dict[int, ProMP]]:
        if self._cache is None:
            assert self.mixture is not None
            comps = self.mixture.components
            p = self.mixture.n_gate
            means = np.array([c.mean[:p] for c in comps]).reshape(len(comps), p)
            chols = np.array([c.expert.chol[:p, :p] for c in comps]).reshape(len(comps), p, p)
            log_alphas = np.log(self.mixture.alphas) if comps else np.zeros(0)
            cache = GateCache.build(means, chols, log_alphas, tuple(c.id for c in comps))
            experts = {
                c.id: ProMP(self.basis, self.n_human + self.n_robot, c.expert) for c in comps
            }
            self._cache = (cache, experts)
        return self._cache

    def expert(self, component_id: int) -> ProMP:
        return self._decision_cache()[1][component_id]

    def decide(
        self,
        times_s: npt.ArrayLike,
        human: npt.ArrayLike,
        subject: str = "",
        *,
        component_id: int | None = None,
    ) -> Decision:
        """Eq. (2.13)-(2.14) for an observed (partial) human motion ``(T, Dh)`` from its start.

        The observation is normalised like the demonstrations (its first sample is the
        motion start), sub-sampled to ``max_observation_samples`` and scored over the
        phase-end grid; the robot trajectory spans the whole motion, phase 0..1, and
        ``duration_s`` is the estimated duration of the whole motion (module doc).
        ``component_id`` skips the gate: that component is conditioned whatever the
        evidence (baselines that know the label).
        """
        t = np.asarray(times_s, dtype=np.float64)
        h = np.asarray(human, dtype=np.float64)
        if self.mixture is None:
            raise LibraryError("the library is empty")
        if h.ndim != 2 or h.shape[1] != self.n_human or t.shape != (h.shape[0],):
            raise LibraryError(f"observation must be (T, {self.n_human}) with times (T,)")
        if t.size < 2:
            raise LibraryError("an observation needs at least 2 samples")
        norm = self.normalise_human(h, subject)
        u = self.progress(t, norm)
        keep = np.unique(
            np.round(np.linspace(0, t.size - 1, min(t.size, self.config.max_observation_samples)))
        ).astype(np.intp)
        cache, experts = self._decision_cache()
        if component_id is not None:
            k = cache.ids.index(component_id)
            cache = GateCache(
                cache.means[k : k + 1],
                cache.precisions[k : k + 1],
                cache.log_dets[k : k + 1],
                np.zeros(1),
                (component_id,),
            )
        grid = np.linspace(self.config.phase_grid_min, 1.0, self.config.phase_grid_size)
        dec = decide(
            cache,
            experts,
            self.n_human,
            u[keep],
            norm[keep],
            self.config.observation_noise_var_nu2,
            grid,
            self.config.runtime_novelty_p,
            self.config.trajectory_samples,
            force=component_id is not None,
        )
        elapsed = float(t[-1] - t[0])
        if self.config.phase_mode == "time":
            duration = elapsed / max(dec.phase_end, 1e-6)
        elif dec.component_id >= 0:
            comp = self.mixture.component(dec.component_id)
            duration = estimate_duration(comp.duration_s, comp.timing, dec.phase_end, t, u)
        else:
            duration = 0.0
        return replace(dec, duration_s=duration)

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
                    support=c.support,
                    age=c.age,
                    demo_ids=c.demo_ids,
                    duration_s=c.duration_s,
                    timing=tuple(float(x) for x in c.timing),
                )
                for c in comps
            ],
            next_id=0 if self.mixture is None else self.mixture.next_id,
            demonstrations=self.demonstrations,
            log_sequence=self.log_sequence,
        )

    def to_bytes(self) -> bytes:
        return msgspec.msgpack.encode(self.to_file())

    def save(self, path: Path | str) -> None:
        """Atomic: a reader sees the previous file or this one, never half of it."""
        atomic_write_bytes(path, self.to_bytes())

    @classmethod
    def from_bytes(cls, data: bytes, source: str = "library") -> SkillLibrary:
        try:
            head = msgspec.msgpack.decode(data, type=_FormatOnly)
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
        lib = cls(record.config)
        lib.human_columns = record.human_columns
        lib.robot_columns = record.robot_columns
        lib.log_sequence = record.log_sequence
        try:
            lib.workspaces = {k: Workspace(w.lower, w.upper) for k, w in record.workspaces.items()}
            if record.human_columns:
                n = record.config.n_basis
                mix = IncrementalMixture(
                    record.config, lib.n_human * n, (lib.n_human + lib.n_robot) * n
                )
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
                    )
                    for c in record.components
                ]
                mix.next_id = record.next_id
                mix.demonstrations = record.demonstrations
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


def learn_all(library: SkillLibrary, demos: Sequence[Demonstration]) -> list[LearnResult]:
    """Learn demonstrations in the given order."""
    return [library.learn(d) for d in demos]


class _FormatOnly(msgspec.Struct):
    format: str


def bounding_workspace(demos: Sequence[Demonstration]) -> Workspace:
    """The human samples' bounding box (all demonstrations), a stand-in for a calibration."""
    points = np.concatenate([np.asarray(d.human) for d in demos])
    lo, hi = points.min(axis=0), points.max(axis=0)
    if np.any(hi <= lo):
        raise LibraryError("the demonstrations do not span every dimension: set a workspace")
    return Workspace(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def timing_profile(times_s: npt.ArrayLike, progress: npt.ArrayLike) -> Array:
    """Time fraction ``(L,)`` at which ``progress`` ``(T,)`` first reached each of TIMING_LEVELS."""
    t = np.asarray(times_s, dtype=np.float64)
    u = np.asarray(progress, dtype=np.float64)
    span = float(t[-1] - t[0])
    idx = np.array([int(np.argmax(u >= lvl - 1e-9)) for lvl in TIMING_LEVELS])
    out: Array = (t[idx] - t[0]) / span if span > 0 else np.ones(TIMING_LEVELS.size)
    return out


def estimate_duration(
    prior_s: float,
    timing: npt.ArrayLike,
    phase: float,
    times_s: npt.ArrayLike,
    progress: npt.ArrayLike,
) -> float:
    """Duration of the whole motion from an observation (module doc), never shorter than it.

    ``times_s`` ``(T,)`` and ``progress`` ``(T,)`` (within the observation, 0..1) are the
    observation, ``phase`` the estimated progress of its last sample. For each timing level
    :math:`\\ell \\le \\min(p, \\ell_{max})` the observation took :math:`t_\\ell` to reach
    it, where the component expects :math:`D \\tau_k(\\ell)`: least squares gives
    :math:`D = \\sum t_\\ell\\tau_\\ell / \\sum \\tau_\\ell^2`. Levels above
    :math:`\\ell_{max} = 0.8` are left out: when the hand slows into the goal, the last
    percent of the path is reached at very different times (marker noise in the dead band).
    The estimate is blended with the component's mean duration with weight
    :math:`\\min(p, \\ell_{max}) / \\ell_{max}`.
    """
    t = np.asarray(times_s, dtype=np.float64)
    u = np.asarray(progress, dtype=np.float64)
    tau = np.asarray(timing, dtype=np.float64)
    elapsed = float(t[-1] - t[0])
    top = min(max(phase, 0.0), _TIMING_TOP)
    use = top + 1e-9 >= TIMING_LEVELS
    if tau.size != TIMING_LEVELS.size or not use.any():
        return max(prior_s, elapsed)
    reach = u * phase
    t_l = np.array([t[int(np.argmax(reach >= lvl - 1e-9))] - t[0] for lvl in TIMING_LEVELS[use]])
    tau_l = tau[use]
    measured = float(t_l @ tau_l / (tau_l @ tau_l)) if float(tau_l @ tau_l) > 0 else prior_s
    w = top / _TIMING_TOP
    return max(w * measured + (1.0 - w) * prior_s, elapsed)
