"""``kobo demo``: the main job on the embedded default.

The demo process opens the router in-process, prepares what the services learn from
(generated salad demonstrations of one subject), starts every available service of
:mod:`kobo.services.graph` as a child process (own process group, log file each) and waits for
their liveliness tokens. Then it runs its phases for ``--duration`` seconds in all: the
salad stream of that subject (skills recognise it, the sim moves to the handover), and the
shared-workspace pick-and-place of another person while :class:`~kobo.cli.refill.
RefillDriver` asks the adaptation service for refills. Finally it stops everything in
reverse order and checks the recording. It prints a short summary and exits 0 only when
every service stayed up and the recording holds the wrist stream and the joint state.
"""

from __future__ import annotations

import collections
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
from kobo.common.bus import DEFAULT_ENDPOINT, Bus, BusConfig, BusError, open_session
from kobo.common.config import write_config
from kobo.common.keys import Keys
from kobo.common.logs import configure_logging
from kobo.common.messages import (
    AdaptedTrajectory,
    EpisodeResult,
    RLDecision,
    RobotTrajectory,
    SkillActivation,
)
from kobo.common.net import free_port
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
    """Inject one scenario for ``duration_s``; the pick-and-place phase also drives refills."""
    subject = plan.salad_subject if phase == "salad" else plan.pickplace_subject
    injector = injector_node(phase, subject, plan.seed)
    child = start_child(injector, node_command(injector, listen, cell), log_dir)
    children.append(child)
    driver = None
    if phase == "pickplace":
        from kobo.cli.refill import RefillDriver

        driver = RefillDriver(bus, plan.seed)
        driver.start()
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
@click.option("--seed", default=1, show_default=True)
@click.option("--only", multiple=True, help="Run only these services (sim and bridge always).")
def demo(
    duration: float,
    record: Path | None,
    listen: str,
    cell: str,
    scenario: str,
    seed: int,
    only: tuple[str, ...],
) -> None:
    """Router + sim + bridge + services + an injected scenario, then a summary."""
    configure_logging("console", "info", service="demo")
    # Children run in their own sessions (so a Ctrl-C reaches only us and we stop them in
    # order): SIGTERM must unwind through the cleanup below too, or they are orphaned.
    signal.signal(signal.SIGTERM, _terminate)
    if duration <= 0:
        raise click.UsageError("--duration must be positive")
    run_dir = record.parent if record else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    record = record or run_dir / "kobo.rrd"
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    record.unlink(missing_ok=True)
    plan = DemoPlan(run_dir, record, scenario, seed, teach_port=free_port())
    keys = Keys(cell)
    selected = tuple({*only, "sim", "bridge"}) if only else ()
    try:
        graph = nodes(selected, include_router=False)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    started = time.monotonic()
    children: list[Child] = []
    codes: dict[str, int] = {}
    traffic = Traffic()
    try:
        with open_session(BusConfig(mode="router", listen=(listen,), connect=())) as router:
            # Counted on the router's own session: it sees every sample of the cell once.
            router_bus = Bus(router, service="demo-router", keys=keys)
            router_bus.subscribe_raw(keys.everything, traffic.on_payload)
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
    summarise(traffic, activity, codes, record, time.monotonic() - started)


@dataclass(frozen=True)
class DemoPlan:
    """Where the demo keeps its files and what it injects."""

    run_dir: Path
    record: Path
    scenario: str
    seed: int
    teach_port: int

    # The salad generator's subject<K> is the same person as `inject --subject subject<K>`.
    salad_subject: str = "subject1"
    pickplace_subject: str = "alice"

    @property
    def phases(self) -> list[str]:
        return ["salad", "pickplace"] if self.scenario == "both" else [self.scenario]


def _generate_salad(plan: DemoPlan, data: Path) -> None:
    generate = [kobo_executable(), "generate", "salad", "--out", str(data)]
    generate += ["--subjects", "1", "--per-skill", "6", "--seed", str(plan.seed)]
    result = subprocess.run(generate, capture_output=True, text=True, timeout=120, check=False)
    if result.returncode != 0:
        tail = (result.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise click.ClickException(f"generating salad demonstrations failed: {tail}")


def service_config(node: Node, plan: DemoPlan) -> msgspec.Struct | None:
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


def prepare(node: Node, plan: DemoPlan) -> list[str]:
    """Per-node flags of the demo: its config file (section = node name) and extras."""
    if node.name == "bridge":
        return ["--record", str(plan.record), "--no-serve"]
    if node.name == "teach":
        return ["--port", str(plan.teach_port)]
    config = service_config(node, plan)
    if config is None:
        return []
    path = write_config(plan.run_dir / "config" / f"{node.name}.toml", config, node.name)
    return ["--config", str(path)]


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

    def _on_adapted(self, message: AdaptedTrajectory, _key: str) -> None:
        with self.lock:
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


def summarise(
    traffic: Traffic, activity: Activity, codes: dict[str, int], record: Path, elapsed_s: float
) -> None:
    from kobo.services.bridge import entity_paths

    failed = {name: code for name, code in codes.items() if code not in (0, -signal.SIGTERM)}
    click.echo(f"\nKobo demo: {elapsed_s:.1f} s, services stopped cleanly: {not failed}")
    with traffic.lock:
        keys_seen = sorted(traffic.counts)
    for key in keys_seen:
        click.echo(f"  {key:<48} {traffic.counts[key]:>7} msgs  {traffic.rate_hz(key):7.1f} Hz")
    with activity.lock:
        states = ", ".join(f"{k}: {v}" for k, v in sorted(activity.activations.items()))
        click.echo(
            f"  skills: activations ({states or 'none'}), skills recognised "
            f"{sorted(activity.skills_seen)}, robot trajectories {activity.robot_trajectories}"
        )
        click.echo(
            f"  adaptation: {activity.adapted} adapted plans (mode {sorted(activity.modes)}), "
            f"min predicted distance {activity.min_predicted_distance_m:.3f} m, "
            f"refill legs sent/finished {activity.refills[0]}/{activity.refills[1]}"
        )
        click.echo(f"  learner: {activity.decisions} decisions, {activity.episodes} episodes")
    paths = entity_paths(record) if record.exists() else set()
    wrist = any(p.startswith("mocap/") and p.endswith("/wrist") for p in paths)
    joints = any("joint_state" in p for p in paths)
    click.echo(
        f"  recording {record}: {len(paths)} entities (wrist: {wrist}, joint state: {joints})"
    )
    problems = []
    if failed:
        problems.append(f"exit codes {failed}")
    if not (wrist and joints):
        problems.append("recording lacks the wrist stream or the joint state")
    if problems:
        raise click.ClickException("; ".join(problems))
