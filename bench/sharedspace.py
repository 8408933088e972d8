"""The shared-workspace task of thesis fig. 3.5, in-process on sim time (kobo bench sharedspace).

Pieces: the MuJoCo Panda (:class:`kobo.services.sim.PandaSim`, followed through IK), the
reactive simulated person (:mod:`kobo.scenarios.reactive`), the goal-directed predictor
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
3. Every frame (150 Hz) the person moves (waiting when the robot blocks the next reach),
   the noisy wrist sample goes to the predictor, and the distance between the person's
   true wrist and the robot's end effector (TCP) is recorded; every ``replan_every_frames``
   frames the predictor rolls its particles and the adapter replans; the plan goes to the
   sim as a :class:`~kobo.common.messages.TaskTrajectory`.

Figures (:class:`SharedSpaceResult`): ``min_distance_m`` (wrist to TCP), ``time_below_margin_s``
(distance below ``margin_m``), ``collisions`` (entries into distance < ``collision_m``),
``robot_pieces`` (deliveries at E), ``robot_idle_s`` (grasping or stopped),
``human_idle_s`` (waiting for the robot), ``replan_ms_p50`` / ``replan_ms_p95``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from kobo.common import messages as m
from kobo.common.messages import AdaptationMode
from kobo.scenarios.motion import RATE_HZ, MarkerNoise
from kobo.scenarios.pickplace import LAYOUT, PickPlaceLayout, pickplace_stream
from kobo.scenarios.reactive import ReactiveHuman
from kobo.scenarios.refill import RefillTask, learn_refill_promps
from kobo.services.adaptation.adapter import Adapter, Prediction
from kobo.services.adaptation.config import AdapterConfig
from kobo.services.adaptation.spatial import DeformationProblem

if TYPE_CHECKING:
    from kobo.services.perception import Perception

__all__ = ["SharedSpaceConfig", "SharedSpaceResult", "run_sharedspace"]

FloatArray = npt.NDArray[np.float64]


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
        margin_m: the safety margin whose undercut time is reported.
        collision_m: wrist-to-TCP distance counted as a collision (wrist + hand radii).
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
    margin_m: float = 0.15
    collision_m: float = 0.08
    particles: int = 50
    steps: int = 20
    step_dt_s: float = 0.1
    stale_after_s: float = 0.3
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    layout: PickPlaceLayout = LAYOUT

    def __post_init__(self) -> None:
        if self.duration_s <= 0.0 or self.warmup_s < 0.0 or self.replan_every_frames < 1:
            raise ValueError("need duration_s > 0, warmup_s >= 0, replan_every_frames >= 1")


@dataclass(frozen=True)
class SharedSpaceResult:
    """Figures of one run (see the module docstring)."""

    mode: str
    seed: int
    duration_s: float
    min_distance_m: float
    time_below_margin_s: float
    collisions: int
    robot_pieces: int
    robot_idle_s: float
    human_idle_s: float
    replan_ms_p50: float
    replan_ms_p95: float
    human_assemblies: int = 0
    infeasible_replans: int = 0

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def _learn_goals(perception: Perception, config: SharedSpaceConfig) -> None:
    """Thesis mode 1: the person alone; ``warmup_s = 0`` seeds the true goals instead."""
    if config.warmup_s <= 0.0:
        perception.seed_goals(np.stack(list(config.layout.goals().values())))
        return
    stream = pickplace_stream(config.seed + 10_000, config.warmup_s, layout=config.layout).sampled
    for t, x in zip(stream.stream.times_s, stream.stream.positions_m, strict=True):
        perception.update(float(t), x)


def run_sharedspace(
    config: SharedSpaceConfig,
    problem_sink: Callable[[DeformationProblem], None] | None = None,
) -> SharedSpaceResult:
    """Run the task (see the module docstring) and return its figures.

    ``problem_sink`` receives every spatial-deformation problem (eq. 3.1) of the run.
    """
    # Heavy imports here: the CLI module stays light for `kobo --help`.
    from kobo.services.perception import Perception, TrackerConfig
    from kobo.services.sim import PandaSim, SimConfig

    rng = np.random.default_rng(config.seed)
    human_rng, noise_rng, demo_rng = rng.spawn(3)
    promps = learn_refill_promps(config.layout, demo_rng)

    perception = Perception(TrackerConfig(seed=config.seed))
    _learn_goals(perception, config)
    t_offset = config.warmup_s + 1.0  # the working phase continues the predictor's clock

    sim = PandaSim(SimConfig())
    f_pos = promps["F->E"].positions([0.0])[0]
    sim.command(m.TaskTarget(position_m=(float(f_pos[0]), float(f_pos[1]), float(f_pos[2]))))
    sim.advance(2.5)
    t_base = sim.sim_time_s

    human = ReactiveHuman(human_rng, layout=config.layout)
    noise = MarkerNoise(noise_rng, std_m=0.01, white_std_m=0.002, rate_hz=RATE_HZ)
    frame_dt = 1.0 / RATE_HZ
    n_frames = round(config.duration_s * RATE_HZ)
    noise_block = noise.sample(n_frames)

    task = RefillTask(grasp_s=config.grasp_s)
    adapter: Adapter | None = Adapter(
        promps[task.leg], config.adapter, config.mode, 0.0, problem_sink
    )
    command_id = 1
    robot_idle = 0.0
    below = 0.0
    collisions = 0
    in_collision = False
    min_distance = math.inf
    replan_ms: list[float] = []
    infeasible = 0
    sigma = 1.0

    for k in range(n_frames):
        t = (k + 1) * frame_dt  # task clock, 0 when the robot starts working
        sim.step_until(t_base + t)
        tcp = sim.ee_position()
        wrist = human.position_at(t, tcp)
        perception.update(t_offset + t, wrist + noise_block[k])

        distance = float(np.linalg.norm(wrist - tcp))
        min_distance = min(min_distance, distance)
        if distance < config.margin_m:
            below += frame_dt
        if distance < config.collision_m and not in_collision:
            collisions += 1
        in_collision = distance < config.collision_m

        if adapter is None:  # grasping at a station
            robot_idle += frame_dt
            if task.poll(t):
                adapter = Adapter(promps[task.leg], config.adapter, config.mode, t, problem_sink)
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
        plan = adapter.replan(t, [prediction])
        replan_ms.append(plan.solve_time_ms)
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
    return SharedSpaceResult(
        mode=config.mode,
        seed=config.seed,
        duration_s=config.duration_s,
        min_distance_m=min_distance,
        time_below_margin_s=below,
        collisions=collisions,
        robot_pieces=task.pieces,
        robot_idle_s=robot_idle,
        human_idle_s=human.stats.idle_s,
        replan_ms_p50=float(np.percentile(times, 50)),
        replan_ms_p95=float(np.percentile(times, 95)),
        human_assemblies=human.stats.assemblies,
        infeasible_replans=infeasible,
    )
