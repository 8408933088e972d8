"""``kobo demo``: the main job on the embedded default.

The demo process opens the router in-process, prepares what the services learn from
(generated salad demonstrations of one subject), starts every available service of
:mod:`kobo.services.graph` as a child process (own process group, log file each) and waits for
their liveliness tokens. Then it runs its phases for ``--duration`` seconds in all: the
salad stream of that subject (skills recognise it, the sim moves to the handover), and the
shared-workspace pick-and-place of another person while :class:`~kobo.cli.refill.
RefillDriver` asks the adaptation service for refills, and -- with ``--phases assist`` --
one assistive session: the person works in the shared space while the learner learns the
sorting task from a simulated teacher at the console (:class:`~kobo.cli.teacher.
SimulatedTeacher`), every action a learned task-space skill (``kobo generate skills``)
sent to the adaptation service, which adapts it around the predicted person and commands
the sim. Finally it stops everything in reverse order and checks the recording. It prints a
short summary (``--json``: one JSON object) and exits 0 only when every service stayed up
and the recording holds the wrist stream and the joint state. ``--mcap FILE`` records the
whole bus (``kobo record``) from the router's own session.
"""

from __future__ import annotations

import collections
import json
import math
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO

import click
import msgspec
import structlog

from kobo.cli.supervise import injector_node, kobo_executable, node_command
from kobo.common.bodies import ArmModel, PandaBodies, clearance
from kobo.common.bus import DEFAULT_ENDPOINT, Bus, BusConfig, BusError, open_session
from kobo.common.config import write_config
from kobo.common.keys import Keys
from kobo.common.logs import configure_logging
from kobo.common.messages import (
    AdaptedTrajectory,
    EpisodeResult,
    JointState,
    PlanResult,
    RLDecision,
    RobotTrajectory,
    SkillActivation,
    WristPose,
)
from kobo.common.net import free_port
from kobo.services.adaptation.config import PersonConfig
from kobo.services.graph import Node, nodes

__all__ = ["demo"]

_log = structlog.get_logger(__name__)


@dataclass
class Child:
    node: Node
    process: subprocess.Popen[bytes]
    log_file: IO[bytes]

    def stop(self) -> int:
        """SIGTERM the whole process group, SIGKILL after the node's stop timeout."""
        timeout_s = self.node.stop_timeout_s
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait()
        self.log_file.close()
        return self.process.returncode


@dataclass
class Traffic:
    """Messages seen per key on the bus (counted from the raw samples, no decoding)."""

    counts: collections.Counter[str] = field(default_factory=collections.Counter)
    first_s: dict[str, float] = field(default_factory=dict)
    last_s: dict[str, float] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_payload(self, key: str, _payload: bytes) -> None:
        now = time.monotonic()
        with self.lock:
            self.counts[key] += 1
            self.first_s.setdefault(key, now)
            self.last_s[key] = now

    def rate_hz(self, key: str) -> float:
        with self.lock:
            span = self.last_s.get(key, 0.0) - self.first_s.get(key, 0.0)
            return (self.counts[key] - 1) / span if span > 0 else 0.0


def run_phase(
    phase: str,
    plan: DemoPlan,
    bus: Bus,
    children: list[Child],
    listen: str,
    cell: str,
    log_dir: Path,
    activity: Activity,
    duration_s: float,
) -> None:
    """Inject one scenario for ``duration_s``; the pick-and-place phase also drives refills,
    the assist phase runs the learner with skills and a simulated teacher."""
    subject = plan.salad_subject if phase == "salad" else plan.pickplace_subject
    injector = injector_node("salad" if phase == "salad" else "pickplace", subject, plan.seed)
    child = start_child(injector, node_command(injector, listen, cell), log_dir)
    children.append(child)
    # The phase's time counts from the stream's start: a loaded machine takes seconds to
    # start a process, and a short phase would otherwise see no stream at all.
    if injector.name not in bus.wait_for_services({injector.name}, 40.0, lambda: exited(children)):
        raise click.ClickException(f"{injector.name} is not up after 40 s (logs: {log_dir})")
    driver = None
    teacher = None
    learner: Child | None = None
    if phase == "pickplace":
        from kobo.cli.refill import RefillDriver

        driver = RefillDriver(bus, plan.seed)
        driver.start()
    if phase == "assist":
        from kobo.cli.teacher import SimulatedTeacher

        node = next(n for n in nodes(("learner",), include_router=False) if n.name == "learner")
        command = node_command(node, listen, cell, prepare(node, plan, assist=True))
        learner = start_child(node, command, log_dir)
        children.append(learner)
        seen = bus.wait_for_services({"learner"}, 40.0, abort=lambda: exited(children))
        if "learner" not in seen:
            raise click.ClickException(f"the learner is not up after 40 s (logs: {log_dir})")
        teacher = SimulatedTeacher(bus, "sorting")
        teacher.start()
        activity.assisting = True
    _log.info("demo.phase", phase=phase, subject=subject, duration_s=round(duration_s, 1))
    try:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            reason = exited(children)
            if reason:
                raise click.ClickException(f"{reason} (logs: {log_dir})")
            time.sleep(0.1)
    finally:
        if driver is not None:
            driver.stop()
            with activity.lock:
                activity.refills = (driver.plans_sent, driver.plans_finished)
        if teacher is not None:
            teacher.stop()
            activity.assisting = False
            with activity.lock:
                activity.assist.teacher_inputs = teacher.inputs
    if learner is not None:
        learner.stop()
        children.remove(learner)
    child.stop()
    children.remove(child)


def _terminate(signum: int, _frame: FrameType | None) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not cut the cleanup
    raise SystemExit(128 + signum)


def start_child(node: Node, command: list[str], log_dir: Path) -> Child:
    log_file = (log_dir / f"{node.name}.log").open("wb")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    process = subprocess.Popen(
        command, stdout=log_file, stderr=subprocess.STDOUT, start_new_session=True, env=env
    )
    return Child(node, process, log_file)


def exited(children: list[Child]) -> str | None:
    """Which children have exited (the demo cannot go on), or None."""
    dead = [c.node.name for c in children if c.process.poll() is not None]
    return f"service(s) exited: {', '.join(dead)}" if dead else None


@click.command()
@click.option("--duration", default=20.0, show_default=True, help="Seconds of injected scenario.")
@click.option(
    "--record",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Recording to write [default: runs/demo-<time>/kobo.rrd].",
)
@click.option("--listen", default=DEFAULT_ENDPOINT, show_default=True, help="Router endpoint.")
@click.option("--cell", default="lab", show_default=True)
@click.option(
    "--scenario",
    type=click.Choice(["both", "salad", "pickplace"]),
    default="both",
    show_default=True,
    help="both: salad skills for the first half, shared-workspace refills for the second.",
)
@click.option(
    "--phases",
    default=None,
    metavar="P[,P...]",
    help="Phases in order, from salad, pickplace, assist [default: as --scenario]; "
    "assist: the learner learns sorting from a simulated teacher, every action a learned "
    "skill adapted around the person in the shared space.",
)
@click.option("--seed", default=1, show_default=True)
@click.option("--only", multiple=True, help="Run only these services (sim and bridge always).")
@click.option(
    "--mcap",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also record the whole bus into this MCAP file.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON object.")
def demo(
    duration: float,
    record: Path | None,
    listen: str,
    cell: str,
    scenario: str,
    phases: str | None,
    seed: int,
    only: tuple[str, ...],
    mcap: Path | None,
    as_json: bool,
) -> None:
    """Router + sim + bridge + services + an injected scenario, then a summary."""
    configure_logging("console", "info", service="demo")
    # Children run in their own sessions (so a Ctrl-C reaches only us and we stop them in
    # order): SIGTERM must unwind through the cleanup below too, or they are orphaned.
    signal.signal(signal.SIGTERM, _terminate)
    if duration <= 0:
        raise click.UsageError("--duration must be positive")
    chosen = ["salad", "pickplace"] if scenario == "both" else [scenario]
    if phases is not None:
        chosen = [p.strip() for p in phases.split(",") if p.strip()]
        unknown = sorted(set(chosen) - set(PHASES))
        if unknown or not chosen:
            raise click.UsageError(
                f"--phases: unknown phase(s) {', '.join(unknown) or '(none given)'} "
                f"(expected {', '.join(PHASES)})"
            )
    run_dir = record.parent if record else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    record = record or run_dir / "kobo.rrd"
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    record.unlink(missing_ok=True)
    plan = DemoPlan(run_dir, record, scenario, seed, teach_port=free_port(), order=tuple(chosen))
    keys = Keys(cell)
    selected = tuple({*only, "sim", "bridge"}) if only else ()
    try:
        graph = nodes(selected, include_router=False)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    if "assist" in plan.phases:
        # The assist phase starts the learner itself (with skills), and it needs these.
        graph = [n for n in graph if n.name != "learner"]
        if "salad" not in plan.phases:
            graph = [n for n in graph if n.name != "skills"]  # no salad, no salad data
        names = {n.name for n in graph}
        needed = {"sim", "perception", "adaptation"} - names
        if needed and selected:
            graph = nodes(tuple({*selected, *needed}), include_router=False)
            graph = [n for n in graph if n.name != "learner"]
    recorder = None
    if mcap is not None:
        from kobo.cli.record import McapRecorder

        recorder = McapRecorder(mcap, cell)
    started = time.monotonic()
    children: list[Child] = []
    codes: dict[str, int] = {}
    traffic = Traffic()
    try:
        with open_session(BusConfig(mode="router", listen=(listen,), connect=())) as router:
            # Counted on the router's own session: it sees every sample of the cell once.
            router_bus = Bus(router, service="demo-router", keys=keys)
            router_bus.subscribe_raw(keys.everything, traffic.on_payload)
            if recorder is not None:
                recorder.attach(router_bus)
            with open_session(BusConfig(connect=(listen,), cell=cell)) as session:
                bus = Bus(session, service="demo", keys=keys)
                activity = Activity(bus)
                for node in graph:
                    extra = prepare(node, plan)
                    children.append(
                        start_child(node, node_command(node, listen, cell, extra), log_dir)
                    )
                names = {n.name for n in graph}
                seen = bus.wait_for_services(names, 40.0, abort=lambda: exited(children))
                if not names <= seen:
                    raise click.ClickException(
                        f"not up after 40 s: {', '.join(sorted(names - seen))} (logs: {log_dir})"
                    )
                _log.info(
                    "demo.services_up",
                    services=sorted(seen),
                    after_s=round(time.monotonic() - started, 1),
                )
                for phase in plan.phases:
                    run_phase(
                        phase,
                        plan,
                        bus,
                        children,
                        listen,
                        cell,
                        log_dir,
                        activity,
                        duration / len(plan.phases),
                    )
                codes = {c.node.name: c.stop() for c in reversed(children)}
                children.clear()
                bus.close()
            router_bus.close()
    except BusError as exc:
        raise click.ClickException(str(exc)) from exc
    finally:
        for child in reversed(children):
            child.stop()
        if recorder is not None:
            recorder.close()
    summarise(traffic, activity, codes, record, time.monotonic() - started, mcap, as_json)


PHASES = ("salad", "pickplace", "assist")


@dataclass(frozen=True)
class DemoPlan:
    """Where the demo keeps its files and what it injects."""

    run_dir: Path
    record: Path
    scenario: str
    seed: int
    teach_port: int
    order: tuple[str, ...] = ()  # the phases in order (empty: from ``scenario``)

    # The salad generator's subject<K> is the same person as `inject --subject subject<K>`.
    salad_subject: str = "subject1"
    pickplace_subject: str = "alice"

    @property
    def phases(self) -> list[str]:
        if self.order:
            return list(self.order)
        return ["salad", "pickplace"] if self.scenario == "both" else [self.scenario]

    @property
    def skill_library(self) -> Path:
        return self.run_dir / "state" / "skills" / "sorting-skills.json"


def _generate_salad(plan: DemoPlan, data: Path) -> None:
    generate = [kobo_executable(), "generate", "salad", "--out", str(data)]
    generate += ["--subjects", "1", "--per-skill", "6", "--seed", str(plan.seed)]
    result = subprocess.run(generate, capture_output=True, text=True, timeout=120, check=False)
    if result.returncode != 0:
        tail = (result.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise click.ClickException(f"generating salad demonstrations failed: {tail}")


def _write_skills(plan: DemoPlan) -> None:
    """The sorting skills the learner executes (as ``kobo generate skills`` writes them)."""
    import numpy as np

    from kobo.common.promp.task import save_promps
    from kobo.scenarios.robot_tasks import learn_task_skills

    save_promps(plan.skill_library, learn_task_skills("sorting", np.random.default_rng(plan.seed)))


def service_config(node: Node, plan: DemoPlan, assist: bool = False) -> msgspec.Struct | None:
    """The demo's typed config of ``node`` (None: the service's defaults).

    State lives in the run directory, never in the shared ``runs/``.
    """
    from kobo.services.learner.config import LearnerConfig
    from kobo.services.perception.config import PerceptionServiceConfig
    from kobo.services.skills.config import SkillsConfig

    state = plan.run_dir / "state"
    if node.name == "skills":
        data = plan.run_dir / "data"
        _generate_salad(plan, data)
        return SkillsConfig(
            learn_dir=str(data / plan.salad_subject),
            subjects=(plan.salad_subject,),
            calibration_dir=str(data),
            library_path=str(state / "skills" / "library.kobo"),
            demo_log_path=str(state / "skills" / "demonstrations.log"),
        )
    if node.name == "perception":
        return PerceptionServiceConfig(state_dir=str(state / "perception"))
    if node.name == "adaptation" and (assist or "assist" in plan.phases):
        # The adaptation service executes the learner's skills by name: the same library.
        # It starts with the other services (only the learner restarts for the assist phase).
        from kobo.services.adaptation.config import AdaptationConfig

        _write_skills(plan)
        return AdaptationConfig(skill_library_path=str(plan.skill_library))
    if node.name == "learner" and assist:
        # A simulated teacher answers at once; the windows close on its input.
        _write_skills(plan)
        return LearnerConfig(
            task="sorting",
            motion="skills",
            skill_library_path=str(plan.skill_library),
            advice_window_s=2.0,
            question_window_s=2.0,
            feedback_window_s=2.0,
            repeat_s=0.5,
            plan_timeout_s=20.0,
            state_path=str(state / "learner" / "{task}-assist.npz"),
        )
    if node.name == "learner":
        # No teacher in the demo: short windows, so the robot acts on its own and learns.
        return LearnerConfig(
            headless=True,
            task="sorting",
            advice_window_s=0.3,
            question_window_s=0.3,
            feedback_window_s=0.2,
            state_path=str(state / "learner" / "{task}.npz"),
        )
    return None


def prepare(node: Node, plan: DemoPlan, assist: bool = False) -> list[str]:
    """Per-node flags of the demo: its config file (section = node name) and extras."""
    if node.name == "bridge":
        return ["--record", str(plan.record), "--no-serve"]
    if node.name == "teach":
        return ["--port", str(plan.teach_port)]
    config = service_config(node, plan, assist)
    if config is None:
        return []
    path = write_config(plan.run_dir / "config" / f"{node.name}.toml", config, node.name)
    return ["--config", str(path)]


@dataclass
class AssistStats:
    """The assist phase: skills executed, adapted, episodes, teaching, clearance."""

    skill_executions: int = 0  # learner plans naming a skill
    adapted_plans: int = 0  # of those, the ones the adaptation service adapted
    plan_outcomes: collections.Counter[str] = field(default_factory=collections.Counter)
    episodes: int = 0  # finished learner episodes
    teacher_inputs: int = 0
    # body to body, measured: the Panda's links posed from the sim's joint states against
    # the person's arm from their wrist stream (its shoulder/elbow markers, or the
    # adaptation service's two-link arm from the default shoulder)
    min_separation_m: float = math.inf
    contacts: int = 0  # entries into separation <= 0
    # the adaptation service's own figure: its robot spheres against the predicted person
    min_predicted_separation_m: float = math.inf
    min_ee_wrist_m: float = math.inf  # end effector to wrist marker
    skills: collections.Counter[str] = field(default_factory=collections.Counter)

    def to_json(self) -> dict[str, object]:
        def metres(value: float) -> float | None:
            return round(value, 4) if math.isfinite(value) else None

        return {
            "skill_executions": self.skill_executions,
            "adapted_plans": self.adapted_plans,
            "plan_outcomes": dict(self.plan_outcomes),
            "episodes": self.episodes,
            "teacher_inputs": self.teacher_inputs,
            "min_separation_m": metres(self.min_separation_m),
            "contacts": self.contacts,
            "min_predicted_separation_m": metres(self.min_predicted_separation_m),
            "min_ee_wrist_m": metres(self.min_ee_wrist_m),
            "skills": dict(self.skills),
        }


class Activity:
    """What the services did, decoded from the bus for the summary."""

    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.activations: collections.Counter[str] = collections.Counter()
        self.skills_seen: set[int] = set()
        self.robot_trajectories = 0
        self.decisions = 0
        self.episodes = 0
        self.adapted = 0
        self.min_predicted_distance_m = float("inf")
        self.modes: set[str] = set()
        self.refills = (0, 0)
        self.assist = AssistStats()
        self.assisting = False
        self._learner_plans: set[int] = set()
        self._adapted_plans: set[int] = set()
        self._wrist: dict[str, WristPose] = {}
        person = PersonConfig()
        self._arm: ArmModel = person.arm()
        self._default_shoulder_m = person.shoulder_m
        self._robot_bodies = PandaBodies()
        self._in_contact = False
        bus.subscribe(bus.keys.adaptation_plan, self._on_plan)
        bus.subscribe(bus.keys.plan_result, self._on_plan_result)
        bus.subscribe(bus.keys.wrist_any, self._on_wrist)
        bus.subscribe(bus.keys.sim_joint_state, self._on_joint_state)
        bus.subscribe(bus.keys.adapted_trajectory, self._on_adapted)
        bus.subscribe(bus.keys.activation_any, self._on_activation)
        bus.subscribe(bus.keys.robot_trajectory, self._on_trajectory)
        bus.subscribe(bus.keys.learner_decision, self._on_decision)
        bus.subscribe(bus.keys.learner_episode, self._on_episode)

    def _on_activation(self, message: SkillActivation, _key: str) -> None:
        with self.lock:
            self.activations[message.state] += 1
            if message.state == "skill":
                self.skills_seen.add(message.skill_id)

    def _on_plan(self, message: RobotTrajectory, _key: str) -> None:
        if message.source != "learner" or not message.skill:
            return
        with self.lock:
            self._learner_plans.add(message.plan_id)
            self.assist.skill_executions += 1
            self.assist.skills[message.skill] += 1

    def _on_plan_result(self, message: PlanResult, _key: str) -> None:
        with self.lock:
            if message.plan_id in self._learner_plans:
                self.assist.plan_outcomes[message.outcome] += 1

    def _on_wrist(self, message: WristPose, key: str) -> None:
        if self.assisting:
            with self.lock:
                self._wrist[key] = message

    def _on_joint_state(self, message: JointState, _key: str) -> None:
        if not self.assisting:
            return
        ee = message.ee_position_m
        with self.lock:
            poses = list(self._wrist.values())
        if not poses:
            return
        robot = self._robot_bodies.capsules(message.position_rad)
        separations: list[float] = []
        for pose in poses:
            shoulder = pose.shoulder_m if pose.shoulder_m is not None else self._default_shoulder_m
            person = self._arm.capsules(pose.position_m, shoulder, pose.elbow_m)
            separations.append(clearance(robot, person).distance_m)
        nearest = min(separations)
        with self.lock:
            for pose in poses:
                d = math.dist(ee, pose.position_m)
                self.assist.min_ee_wrist_m = min(self.assist.min_ee_wrist_m, d)
            self.assist.min_separation_m = min(self.assist.min_separation_m, nearest)
            if nearest <= 0.0 and not self._in_contact:
                self.assist.contacts += 1
            self._in_contact = nearest <= 0.0

    def _on_adapted(self, message: AdaptedTrajectory, _key: str) -> None:
        with self.lock:
            if message.plan_id in self._learner_plans:
                if message.plan_id not in self._adapted_plans:
                    self._adapted_plans.add(message.plan_id)
                    self.assist.adapted_plans += 1
                self.assist.min_predicted_separation_m = min(
                    self.assist.min_predicted_separation_m, message.min_separation_m
                )
            self.adapted += 1
            self.modes.add(message.mode)
            self.min_predicted_distance_m = min(
                self.min_predicted_distance_m, message.min_predicted_distance_m
            )

    def _on_trajectory(self, _message: RobotTrajectory, _key: str) -> None:
        with self.lock:
            self.robot_trajectories += 1

    def _on_decision(self, _message: RLDecision, _key: str) -> None:
        with self.lock:
            self.decisions += 1

    def _on_episode(self, _message: EpisodeResult, _key: str) -> None:
        with self.lock:
            self.episodes += 1
            if self.assisting:
                self.assist.episodes += 1


def summarise(
    traffic: Traffic,
    activity: Activity,
    codes: dict[str, int],
    record: Path,
    elapsed_s: float,
    mcap: Path | None = None,
    as_json: bool = False,
) -> None:
    from kobo.services.bridge import entity_paths

    failed = {name: code for name, code in codes.items() if code not in (0, -signal.SIGTERM)}
    with traffic.lock:
        keys_seen = sorted(traffic.counts)
    rates = {key: traffic.rate_hz(key) for key in keys_seen}
    paths = entity_paths(record) if record.exists() else set()
    wrist = any(p.startswith("mocap/") and p.endswith("/wrist") for p in paths)
    joints = any("joint_state" in p for p in paths)
    channels: dict[str, dict[str, int]] = {}
    if mcap is not None and mcap.exists():
        from kobo.cli.record import summary as mcap_summary

        channels = mcap_summary(mcap)
    with activity.lock:
        data: dict[str, object] = {
            "elapsed_s": round(elapsed_s, 1),
            "services_stopped_cleanly": not failed,
            "exit_codes": codes,
            "traffic": {
                key: {"messages": traffic.counts[key], "rate_hz": round(rates[key], 1)}
                for key in keys_seen
            },
            "skills": {
                "activations": dict(activity.activations),
                "recognised": sorted(activity.skills_seen),
                "robot_trajectories": activity.robot_trajectories,
            },
            "adaptation": {
                "adapted_plans": activity.adapted,
                "modes": sorted(activity.modes),
                "min_predicted_distance_m": activity.min_predicted_distance_m
                if math.isfinite(activity.min_predicted_distance_m)
                else None,
                "refills_sent": activity.refills[0],
                "refills_finished": activity.refills[1],
            },
            "learner": {"decisions": activity.decisions, "episodes": activity.episodes},
            "recording": {
                "path": str(record),
                "entities": len(paths),
                "wrist": wrist,
                "joint_state": joints,
            },
        }
        if mcap is not None:
            data["mcap"] = {
                "path": str(mcap),
                "channels": {k: sum(v.values()) for k, v in sorted(channels.items())},
            }
        if activity.assist.skill_executions or activity.assist.teacher_inputs:
            data["assist"] = activity.assist.to_json()
        states = ", ".join(f"{k}: {v}" for k, v in sorted(activity.activations.items()))
        text = [
            f"\nKobo demo: {elapsed_s:.1f} s, services stopped cleanly: {not failed}",
            *(f"  {k:<48} {traffic.counts[k]:>7} msgs  {rates[k]:7.1f} Hz" for k in keys_seen),
            f"  skills: activations ({states or 'none'}), skills recognised "
            f"{sorted(activity.skills_seen)}, robot trajectories {activity.robot_trajectories}",
            f"  adaptation: {activity.adapted} adapted plans (mode {sorted(activity.modes)}), "
            f"min predicted distance {activity.min_predicted_distance_m:.3f} m, "
            f"refill legs sent/finished {activity.refills[0]}/{activity.refills[1]}",
            f"  learner: {activity.decisions} decisions, {activity.episodes} episodes",
        ]
        if "assist" in data:
            a = activity.assist.to_json()
            text.append(
                f"  assist: {a['skill_executions']} skill executions, {a['adapted_plans']} "
                f"adapted, outcomes {a['plan_outcomes']}, {a['episodes']} episodes, "
                f"{a['teacher_inputs']} teacher inputs, min separation {a['min_separation_m']} m "
                f"body to body ({a['contacts']} contacts; predicted "
                f"{a['min_predicted_separation_m']} m)"
            )
    text.append(
        f"  recording {record}: {len(paths)} entities (wrist: {wrist}, joint state: {joints})"
    )
    if mcap is not None:
        total = sum(sum(v.values()) for v in channels.values())
        text.append(f"  mcap {mcap}: {len(channels)} channels, {total} messages")
    click.echo(json.dumps(data) if as_json else "\n".join(text))
    problems = []
    if failed:
        problems.append(f"exit codes {failed}")
    if not (wrist and joints):
        problems.append("recording lacks the wrist stream or the joint state")
    if problems:
        raise click.ClickException("; ".join(problems))
