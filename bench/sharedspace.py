"""The shared-workspace task of thesis fig. 3.5, in-process on sim time (kobo bench sharedspace).

Pieces: the MuJoCo Panda (:class:`kobo.services.sim.PandaSim`, followed through IK), the
simulated person (:mod:`kobo.scenarios.reactive`: ``oblivious`` by default, as in the
thesis' simulated evaluation, or ``reactive``: waits while the robot blocks the next reach),
the goal-directed predictor
(:class:`kobo.services.perception.Perception`, M particles x S steps), the adaptation
(:mod:`kobo.services.adaptation.adapter`) and the refill task
(:class:`kobo.scenarios.refill.RefillTask`). Everything runs on one simulated clock, as fast
as the CPU allows.

Protocol (thesis 3.3.1):

1. Warm-up without the robot (the thesis' first mode): the predictor learns the goals and
   transition probabilities from ``warmup_s`` of the person doing the task alone
   (generated with marker noise, :func:`kobo.scenarios.pickplace.pickplace_stream`).
2. The robot learns the task-space ProMPs F->E and E->F from generated demonstrations
   (:func:`kobo.scenarios.refill.learn_refill_promps`), moves to F, and then refills E
   from F for ``duration_s``: F->E, grasp time at E (a piece delivered), E->F, grasp time
   at F, and again.
3. Every frame (150 Hz) the person moves, the noisy wrist sample goes to the predictor,
   and the body-to-body separation is recorded: the clearance between the Panda's capsules
   (every link, posed from the sim's joints, :class:`kobo.common.bodies.PandaBodies`) and
   the person's arm (upper arm, forearm, hand; shoulder and elbow from the generator);
   every ``replan_every_frames`` frames the predictor rolls its particles and the adapter
   replans (with the sim's TCP as the observed robot); the plan goes to the sim as a
   :class:`~kobo.common.messages.TaskTrajectory`.

Figures (:class:`SharedSpaceResult`), body to body unless said otherwise:

- ``min_separation_m``; ``contacts`` (entries into separation <= 0); ``time_below_margin_s``
  (separation below ``margin_m``);
- ``ssm_violation_s``: time the robot moved while the separation was below the protective
  separation distance ``S_p`` of ISO/TS 15066 (:mod:`kobo.common.ssm`: the robot's speed
  towards the person from the closest capsule point, its stopping time from the joint
  speeds and the Panda's limits, ``v_h`` = 1.6 m/s, the sensing latency);
- ``robot_pieces`` (deliveries at E), ``robot_idle_s`` (grasping or stopped),
  ``human_idle_s`` (waiting for the robot), ``replan_ms_p50`` / ``replan_ms_p95`` (wall
  time) and ``replan_cpu_ms_p50`` / ``replan_cpu_ms_p95`` (CPU time of the replanning
  thread: on a shared, loaded machine the wall time mostly measures the other processes);
- the point figures of the first version, wrist to TCP: ``min_distance_m``, ``collisions``
  (entries into distance < ``collision_m``);
- ``link_model_error_m_p95``: how far the adapter's link capsules (a forward model,
  :mod:`kobo.services.adaptation.links`, corrected by the joints observed at the previous
  replan) are from the same body points of the real robot, measured before each replan.

``--particle-filter off`` constrains every particle (the thesis' setting; no density filter).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Literal

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common import messages as m
from kobo.common.bodies import ArmModel, Capsules, PandaBodies, clearance
from kobo.common.messages import AdaptationMode
from kobo.common.promp.task import TaskProMP
from kobo.common.ssm import SeparationModel, protective_distance_m, stopping_time_s, violated
from kobo.scenarios.motion import RATE_HZ, MarkerNoise
from kobo.scenarios.pickplace import LAYOUT, PickPlaceLayout, pickplace_stream
from kobo.scenarios.reactive import ReactiveHuman
from kobo.scenarios.refill import LEGS, Leg, RefillTask, learn_refill_promps
from kobo.services.adaptation.adapter import Adapter, Prediction
from kobo.services.adaptation.config import AdapterConfig
from kobo.services.adaptation.links import LinkModel, link_model
from kobo.services.adaptation.spatial import DeformationProblem

if TYPE_CHECKING:
    from kobo.services.perception import Perception

__all__ = [
    "HumanMode",
    "SharedSpaceConfig",
    "SharedSpaceResult",
    "Trace",
    "run_sharedspace",
    "summarise",
]

# Figures whose worst case is the smallest value (the others: the largest).
_WORST_IS_MIN = ("min_separation_m", "min_distance_m", "robot_pieces")
_SUMMARISED = (
    "min_separation_m",
    "contacts",
    "time_below_margin_s",
    "ssm_violation_s",
    "robot_pieces",
    "human_idle_s",
    "robot_idle_s",
    "replan_ms_p50",
    "replan_ms_p95",
    "replan_cpu_ms_p50",
    "replan_cpu_ms_p95",
    "min_distance_m",
    "collisions",
    "link_model_error_m_p95",
)

FloatArray = npt.NDArray[np.float64]
HumanMode = Literal["oblivious", "reactive"]


@dataclass(frozen=True)
class SharedSpaceConfig:
    """One run of the task.

    Attributes:
        mode: adaptation mode (none, spatial, temporal, combined).
        duration_s: sim time with the robot working.
        seed: seeds the person, the noise, the demonstrations and the particles.
        warmup_s: person alone, for the predictor to learn goals and transitions.
        replan_every_frames: frames (1 / 150 s) between replans.
        grasp_s: robot grasp / release time at E and F.
        margin_m: the body-to-body separation whose undercut time is reported.
        collision_m: wrist-to-TCP distance counted as a (point) collision.
        human: ``oblivious`` (never waits) or ``reactive`` (waits while the robot blocks).
        particle_filter: the density filter of the particles (off: the thesis' setting).
        ssm: the constants of the protective separation distance.
        particles, steps, step_dt_s: prediction size ``M``, ``S`` and step.
        stale_after_s: the sim brakes when no newer plan arrives in this time.
        adapter: adaptation parameters.
        layout: the fig. 3.5 positions.
    """

    mode: AdaptationMode = "none"
    duration_s: float = 60.0
    seed: int = 0
    warmup_s: float = 60.0
    replan_every_frames: int = 8
    grasp_s: float = 0.5
    margin_m: float = 0.05
    collision_m: float = 0.08
    human: HumanMode = "oblivious"
    particle_filter: bool = True
    ssm: SeparationModel = field(default_factory=SeparationModel)
    particles: int = 50
    steps: int = 20
    step_dt_s: float = 0.1
    stale_after_s: float = 0.3
    # No wall-time budget for the solver by default: the figures of a seed must not depend
    # on how busy the machine is (the replan times are measured and reported either way;
    # the live service keeps its budget, kobo bench sharedspace --budget-ms uses one)
    adapter: AdapterConfig = field(default_factory=lambda: AdapterConfig(max_solve_ms=1e6))
    layout: PickPlaceLayout = LAYOUT

    def __post_init__(self) -> None:
        if self.duration_s <= 0.0 or self.warmup_s < 0.0 or self.replan_every_frames < 1:
            raise ValueError("need duration_s > 0, warmup_s >= 0, replan_every_frames >= 1")
        if self.human not in ("oblivious", "reactive"):
            raise ValueError(f"unknown human {self.human!r}")

    def adapter_config(self) -> AdapterConfig:
        """The adapter's parameters, the particle filter switched as asked."""
        if self.particle_filter:
            return self.adapter
        return msgspec.structs.replace(self.adapter, min_support_fraction=0.0)


@dataclass(frozen=True)
class SharedSpaceResult:
    """Figures of one run (see the module docstring)."""

    mode: str
    seed: int
    duration_s: float
    min_separation_m: float
    contacts: int
    time_below_margin_s: float
    ssm_violation_s: float
    robot_pieces: int
    human_idle_s: float
    robot_idle_s: float
    replan_ms_p50: float
    replan_ms_p95: float
    min_distance_m: float
    collisions: int
    replan_cpu_ms_p50: float = 0.0
    replan_cpu_ms_p95: float = 0.0
    human_assemblies: int = 0
    infeasible_replans: int = 0
    link_model_error_m_p95: float = 0.0
    human: str = "oblivious"
    particle_filter: bool = True

    def as_dict(self) -> dict[str, float | int | str | bool]:
        return asdict(self)


@dataclass
class Trace:
    """Per-frame record of a run (fig. 3.8 plots): times (F,), separation and S_p (F,)."""

    times_s: list[float] = field(default_factory=list)
    separation_m: list[float] = field(default_factory=list)
    protective_m: list[float] = field(default_factory=list)
    phase_velocity: list[float] = field(default_factory=list)


def _learn_goals(perception: Perception, config: SharedSpaceConfig) -> None:
    """Thesis mode 1: the person alone; ``warmup_s = 0`` seeds the true goals instead."""
    if config.warmup_s <= 0.0:
        perception.seed_goals(np.stack(list(config.layout.goals().values())))
        return
    stream = pickplace_stream(config.seed + 10_000, config.warmup_s, layout=config.layout).sampled
    for t, x in zip(stream.stream.times_s, stream.stream.positions_m, strict=True):
        perception.update(float(t), x)


def _links_for(promps: Mapping[Leg, TaskProMP], config: SharedSpaceConfig) -> dict[str, LinkModel]:
    """The link model of each refill motion (once per run: IK along the mean path)."""
    if not config.adapter.link_geometry:
        return {}
    return {leg: link_model(promps[leg]) for leg in LEGS}


def _perceived_clearance(
    perception: Perception, now_s: float, robot: Capsules, arm: ArmModel, config: AdapterConfig
) -> float:
    """The robot's clearance to the person as perceived (the arm over the retreat lookahead).

    Predicted as far ahead as the adapter's retreat looks, so that a grasp ends when the
    adapter's retreat would start (a person closing at 0.8 m/s is inside the threshold
    before one step's prediction says so).
    """
    steps = config.retreat_lookahead_steps
    predicted = perception.predict(now_s, 20, steps, 0.1)
    wrists = np.asarray(predicted.particles_m).reshape(-1, 3)  # (M * steps, 3)
    a, b, r = arm.hand_capsules(wrists, np.asarray(config.person.shoulder_m))
    person = Capsules(a.reshape(-1, 3), b.reshape(-1, 3), np.tile(r, wrists.shape[0]))
    return clearance(robot, person).distance_m


def run_sharedspace(
    config: SharedSpaceConfig,
    problem_sink: Callable[[DeformationProblem], None] | None = None,
    trace: Trace | None = None,
    progress: Callable[[float], None] | None = None,
) -> SharedSpaceResult:
    """Run the task (see the module docstring) and return its figures.

    ``problem_sink`` receives every spatial-deformation problem (eq. 3.1) of the run;
    ``trace`` (if given) is filled frame by frame; ``progress(fraction)`` is called every
    simulated second.
    """
    # Heavy imports here: the CLI module stays light for `kobo --help`.
    from kobo.services.perception import Perception, TrackerConfig
    from kobo.services.sim import PandaSim, SimConfig

    rng = np.random.default_rng(config.seed)
    human_rng, noise_rng, demo_rng = rng.spawn(3)
    promps = learn_refill_promps(config.layout, demo_rng)
    links = _links_for(promps, config)
    adapter_config = config.adapter_config()

    perception = Perception(TrackerConfig(seed=config.seed))
    _learn_goals(perception, config)
    t_offset = config.warmup_s + 1.0  # the working phase continues the predictor's clock

    sim = PandaSim(SimConfig())
    f_pos = promps["F->E"].positions([0.0])[0]
    sim.command(m.TaskTarget(position_m=(float(f_pos[0]), float(f_pos[1]), float(f_pos[2]))))
    sim.advance(2.5)
    t_base = sim.sim_time_s

    arm = adapter_config.person.arm()
    human = ReactiveHuman(
        human_rng, layout=config.layout, reactive=config.human == "reactive", arm=arm
    )
    noise = MarkerNoise(noise_rng, std_m=0.01, white_std_m=0.002, rate_hz=RATE_HZ)
    frame_dt = 1.0 / RATE_HZ
    n_frames = round(config.duration_s * RATE_HZ)
    noise_block = noise.sample(n_frames)
    robot_bodies = PandaBodies()

    def new_adapter(t: float) -> Adapter:
        return Adapter(
            promps[task.leg], adapter_config, config.mode, t, problem_sink, links.get(task.leg)
        )

    task = RefillTask(grasp_s=config.grasp_s)
    first = new_adapter(0.0)
    retreat_threshold_m = first.retreat_threshold_m()  # the grasp ends as a retreat starts
    adapter: Adapter | None = first
    command_id = 1
    robot_idle = 0.0
    below = 0.0
    collisions = 0
    in_collision = False
    contacts = 0
    in_contact = False
    min_distance = math.inf
    min_separation = math.inf
    ssm_violation = 0.0
    replan_ms: list[float] = []
    replan_cpu_ms: list[float] = []
    model_errors: list[float] = []
    infeasible = 0
    sigma = 1.0
    previous: Capsules | None = None

    for k in range(n_frames):
        t = (k + 1) * frame_dt  # task clock, 0 when the robot starts working
        sim.step_until(t_base + t)
        tcp = sim.ee_position()
        q = sim.position()
        wrist = human.position_at(t, tcp)
        perception.update(t_offset + t, wrist + noise_block[k])

        # Point figures (the first version's): true wrist to TCP.
        distance = float(np.linalg.norm(wrist - tcp))
        min_distance = min(min_distance, distance)
        if distance < config.collision_m and not in_collision:
            collisions += 1
        in_collision = distance < config.collision_m

        # Body figures: the Panda's capsules against the person's arm.
        robot = robot_bodies.capsules(q)
        shoulder, elbow, _ = human.arm_at()
        person = arm.capsules(wrist, shoulder, elbow)
        closest = clearance(robot, person)
        separation = closest.distance_m
        min_separation = min(min_separation, separation)
        if separation < config.margin_m:
            below += frame_dt
        if separation <= 0.0 and not in_contact:
            contacts += 1
        in_contact = separation <= 0.0
        # SSM: speed of the robot's closest point (finite difference of its capsule).
        i = closest.index_a
        speed_towards, speed = 0.0, 0.0
        if previous is not None:
            here = closest.point_a_m
            before = previous.starts[i] + closest.param_a * (previous.ends[i] - previous.starts[i])
            velocity = (here - before) / frame_dt
            speed = float(np.linalg.norm(velocity))
            speed_towards = float(-(velocity @ closest.direction))
        previous = robot
        protective = protective_distance_m(
            speed_towards, stopping_time_s(sim.velocity()), config.ssm
        )
        if violated(separation, protective, speed, config.ssm):
            ssm_violation += frame_dt
        if trace is not None:
            trace.times_s.append(t)
            trace.separation_m.append(separation)
            trace.protective_m.append(protective)
            trace.phase_velocity.append(sigma if adapter is not None else 0.0)
        if progress is not None and k % round(RATE_HZ) == 0:
            progress(k / n_frames)

        if adapter is None:  # grasping at a station
            robot_idle += frame_dt
            # A person reaching into the box the robot is grasping in: leave at once.
            check = task.grasping and k % config.replan_every_frames == 0
            near = (
                check
                and config.mode != "none"
                and _perceived_clearance(perception, t_offset + t, robot, arm, adapter_config)
                < retreat_threshold_m
            )
            if near:
                task.end_grasp()
            if task.poll(t):
                adapter = new_adapter(t)
            continue
        if sigma <= 0.0:
            robot_idle += frame_dt
        if k % config.replan_every_frames:
            continue
        predicted = perception.predict(
            t_offset + t, config.particles, config.steps, config.step_dt_s
        )
        prediction = Prediction(
            np.asarray(predicted.times_s) - t_offset, np.asarray(predicted.particles_m)
        )
        model = adapter.links
        if model.indices is not None:
            # The adapter's link capsules (corrected by the joints of the previous replan)
            # at the robot's TCP vs the real ones, before this replan observes the joints
            a, b = adapter.link_offsets([adapter.phase])
            error = np.maximum(
                np.linalg.norm(robot.starts[model.indices] - (tcp + a[0]), axis=1),
                np.linalg.norm(robot.ends[model.indices] - (tcp + b[0]), axis=1),
            )
            model_errors.append(float(error.max()))
        plan = adapter.replan(t, [prediction], observed_tcp_m=tcp, observed_q_rad=q)
        replan_ms.append(plan.solve_time_ms)
        replan_cpu_ms.append(plan.cpu_time_ms)
        infeasible += int(not plan.feasible)
        sigma = plan.phase_velocity
        sim.command(
            m.TaskTrajectory(
                times_s=m.NDArray.of(plan.times_s),
                positions_m=m.NDArray.of(plan.positions_m),
                stale_after_s=config.stale_after_s,
                command_id=command_id,
            )
        )
        command_id += 1
        if plan.done:
            task.finish_motion(t)
            adapter = None
            end = plan.positions_m[-1]
            sim.command(
                m.TaskTarget(
                    position_m=(float(end[0]), float(end[1]), float(end[2])),
                    command_id=command_id,
                )
            )
            command_id += 1
            sigma = 1.0

    times = np.asarray(replan_ms) if replan_ms else np.zeros(1)
    cpu = np.asarray(replan_cpu_ms) if replan_cpu_ms else np.zeros(1)
    return SharedSpaceResult(
        mode=config.mode,
        seed=config.seed,
        duration_s=config.duration_s,
        min_separation_m=min_separation,
        contacts=contacts,
        time_below_margin_s=below,
        ssm_violation_s=ssm_violation,
        robot_pieces=task.pieces,
        human_idle_s=human.stats.idle_s,
        robot_idle_s=robot_idle,
        replan_ms_p50=float(np.percentile(times, 50)),
        replan_ms_p95=float(np.percentile(times, 95)),
        min_distance_m=min_distance,
        replan_cpu_ms_p50=float(np.percentile(cpu, 50)),
        replan_cpu_ms_p95=float(np.percentile(cpu, 95)),
        collisions=collisions,
        human_assemblies=human.stats.assemblies,
        infeasible_replans=infeasible,
        link_model_error_m_p95=float(np.percentile(model_errors, 95)) if model_errors else 0.0,
        human=config.human,
        particle_filter=config.particle_filter,
    )


def summarise(results: list[SharedSpaceResult]) -> dict[str, dict[str, float | int]]:
    """Per mode over its seeds: ``<figure>_median`` and ``<figure>_worst`` (and ``seeds``).

    The worst case is the minimum for separations and pieces, the maximum otherwise.
    """
    out: dict[str, dict[str, float | int]] = {}
    for mode in dict.fromkeys(r.mode for r in results):
        rows = [r.as_dict() for r in results if r.mode == mode]
        figures: dict[str, float | int] = {"seeds": len(rows)}
        for name in _SUMMARISED:
            values = np.array([float(row[name]) for row in rows])
            figures[f"{name}_median"] = float(np.median(values))
            worst = values.min() if name in _WORST_IS_MIN else values.max()
            figures[f"{name}_worst"] = float(worst)
        out[mode] = figures
    return out
