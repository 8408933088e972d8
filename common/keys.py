"""Every topic Kobo uses, declared once: key, message type and delivery.

Services never write key strings or choose a delivery themselves: they ask a :class:`Keys`
for the cell they run in, and get a typed :class:`Topic` (or :class:`Queryable`) back.
:class:`~kobo.common.bus.Bus` publishes and subscribes through it, so that mypy checks the
message against the topic and zenoh gets the declared reliability, congestion control,
express flag and priority::

    keys = Keys("lab")
    bus.publish(keys.wrist("alice"), WristPose(...))    # Topic[WristPose]
    bus.subscribe(keys.prediction_any, on_prediction)   # on_prediction(HumanPrediction, key)
    status = bus.query(keys.sim_status, SimStatusRequest())   # -> SimStatus

Layout: ``kobo/<cell>/<path>``, ``<cell>`` defaults to ``lab``, ``<subject>`` names a tracked
person and matches :data:`CHUNK_PATTERN`. Health tokens live under the verbatim chunk
``kobo/<cell>/@alive/<service>``, so ``kobo/<cell>/**`` data subscribers never see them.

The key table of ``docs/architecture.md`` is generated from :data:`TOPICS` and
:data:`QUERYABLES` (``python -m kobo.common.keys``); a test fails when the two differ.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, replace
from typing import Any, Generic, Literal, TypeVar

from kobo.common import messages as m
from kobo.common.limits import CHUNK_PATTERN

__all__ = [
    "CHUNK_PATTERN",
    "COMMAND",
    "EVENT",
    "QUERYABLES",
    "ROOT",
    "STREAM",
    "TOPICS",
    "Delivery",
    "Keys",
    "Queryable",
    "QueryableSpec",
    "Topic",
    "TopicSpec",
    "check_chunk",
    "key_table",
    "subject_of",
]

ROOT = "kobo"
_CHUNK = re.compile(CHUNK_PATTERN)

M = TypeVar("M")
Q = TypeVar("Q")
R = TypeVar("R")
Priority = Literal[
    "real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low"
]


def check_chunk(name: str, value: str) -> str:
    """``value`` if it is a valid key chunk (:data:`CHUNK_PATTERN`), else ValueError."""
    if not isinstance(value, str) or not _CHUNK.fullmatch(value):
        raise ValueError(
            f"{name} {value!r} must be 1-64 characters of letters, digits, _ . - "
            "(not starting with . or -)"
        )
    return value


@dataclass(frozen=True, slots=True)
class Delivery:
    """How zenoh carries a topic's samples.

    Attributes:
        reliable: zenoh ``Reliability.RELIABLE`` (retransmitted on lossy links) or best effort.
        block: congestion control: block the producer (``BLOCK``) or drop the sample (``DROP``).
        express: send at once instead of batching with other samples (latency over throughput).
        priority: zenoh priority class; higher classes overtake lower ones under congestion.
    """

    reliable: bool
    block: bool
    express: bool
    priority: Priority = "data"

    def describe(self) -> str:
        parts = [
            "reliable" if self.reliable else "best effort",
            "block" if self.block else "drop",
        ]
        if self.express:
            parts.append("express")
        if self.priority != "data":
            parts.append(self.priority.replace("_", "-"))
        return ", ".join(parts)


# High-rate streams: newest wins downstream, so never stall the producer. Still zenoh-reliable:
# measured with zenoh 1.10 on loopback, best effort lost 182 of a 200-sample burst.
STREAM = Delivery(reliable=True, block=False, express=True)
# Events that must all arrive (demonstrations, teacher input, decisions): block, not drop.
EVENT = Delivery(reliable=True, block=True, express=False)
# Robot commands: must arrive, at once, ahead of everything else.
COMMAND = Delivery(reliable=True, block=True, express=True, priority="real_time")


@dataclass(frozen=True, slots=True)
class TopicSpec(Generic[M]):
    """A topic as declared: its path below ``kobo/<cell>``, type, delivery and manifest.

    ``path`` may hold one ``{subject}`` placeholder. ``message`` is a tagged Struct or a union
    of them (e.g. :data:`~kobo.common.messages.SimCommand`). The manifest fields document
    who produces and consumes it, its rate and how consumers buffer it (dora's node
    manifests); they only feed the generated key table.
    """

    path: str
    message: Any
    delivery: Delivery
    producers: str
    consumers: str
    rate: str
    backpressure: str

    def bind(self, prefix: str, subject: str | None = None) -> Topic[M]:
        """The topic's key in ``prefix`` (``kobo/<cell>``) for ``subject`` (a valid chunk)."""
        if ("{subject}" in self.path) != (subject is not None):
            raise ValueError(f"topic {self.path!r}: subject {subject!r} does not fit")
        path = self.path if subject is None else self.path.replace("{subject}", subject)
        if subject is not None:
            check_chunk("subject", subject)
        return Topic(key=f"{prefix}/{path}", spec=self)

    def pattern(self, prefix: str) -> Topic[M]:
        """Every subject's key (``*`` in place of ``{subject}``): subscribe only."""
        return Topic(key=f"{prefix}/{self.path.replace('{subject}', '*')}", spec=self)


@dataclass(frozen=True, slots=True)
class Topic(Generic[M]):
    """A concrete key of a declared topic; a pattern when it holds a ``*`` (subscribe only)."""

    key: str
    spec: TopicSpec[M]
    override: Delivery | None = None

    @property
    def delivery(self) -> Delivery:
        return self.override or self.spec.delivery

    @property
    def message_type(self) -> Any:
        return self.spec.message

    @property
    def is_pattern(self) -> bool:
        return "*" in self.key

    def with_delivery(self, delivery: Delivery) -> Topic[M]:
        """The same key with another delivery, for a tool that must not lose a sample
        (``kobo inject`` with ``block_on_congestion``). Services use the declared one."""
        return replace(self, override=delivery)

    def __str__(self) -> str:
        return self.key


@dataclass(frozen=True, slots=True)
class QueryableSpec(Generic[Q, R]):
    """A request/reply endpoint as declared: path, request and reply types, manifest."""

    path: str
    request: Any
    reply: Any
    server: str
    purpose: str

    def bind(self, prefix: str) -> Queryable[Q, R]:
        return Queryable(key=f"{prefix}/{self.path}", spec=self)


@dataclass(frozen=True, slots=True)
class Queryable(Generic[Q, R]):
    key: str
    spec: QueryableSpec[Q, R]

    def __str__(self) -> str:
        return self.key


# --- the declarations ------------------------------------------------------------------------
WRIST: TopicSpec[m.WristPose] = TopicSpec(
    "mocap/{subject}/wrist",
    m.WristPose,
    STREAM,
    producers="injector",
    consumers="perception, skills, adaptation (who streams: fail safe), bridge",
    rate="150 Hz per subject",
    backpressure="perception: newest per subject (drops counted); skills: FIFO 3000, newest "
    "dropped when full (a motion must not be reordered)",
)
JOINT_STATE: TopicSpec[m.JointState] = TopicSpec(
    "sim/joint_state",
    m.JointState,
    STREAM,
    producers="sim",
    consumers="adaptation, learner, bridge",
    rate="200 Hz default (>= 100 enforced)",
    backpressure="newest",
)
SIM_COMMAND: TopicSpec[m.SimCommand] = TopicSpec(
    "sim/command",
    m.SimCommand,
    COMMAND,
    producers="skills, adaptation, learner",
    consumers="sim",
    rate="on change / streamed (adaptation 20 Hz)",
    backpressure="newest: a command overwritten before the next 5 ms control tick is not "
    "executed (counted)",
)
SIM_EXECUTED: TopicSpec[m.ExecutedCommand] = TopicSpec(
    "sim/executed",
    m.ExecutedCommand,
    EVENT,
    producers="sim",
    consumers="bridge, callers",
    rate="per accepted command",
    backpressure="callback",
)
SIM_CONTROL: TopicSpec[m.ControlState] = TopicSpec(
    "sim/control",
    m.ControlState,
    EVENT,
    producers="sim",
    consumers="bridge, console, control clients",
    rate="on change, and every 1 s",
    backpressure="newest",
)
SIM_EVENTS: TopicSpec[m.TaskEvent] = TopicSpec(
    "sim/events",
    m.TaskEvent,
    EVENT,
    producers="tools",
    consumers="bridge",
    rate="sporadic",
    backpressure="FIFO",
)
GOALS: TopicSpec[m.GoalModel] = TopicSpec(
    "perception/{subject}/goals",
    m.GoalModel,
    EVENT,
    producers="perception",
    consumers="bridge",
    rate="on change (and on a subject's first frame)",
    backpressure="callback",
)
BELIEF: TopicSpec[m.GoalBelief] = TopicSpec(
    "perception/{subject}/belief",
    m.GoalBelief,
    STREAM,
    producers="perception",
    consumers="bridge",
    rate="every accepted frame",
    backpressure="newest",
)
PREDICTION: TopicSpec[m.HumanPrediction] = TopicSpec(
    "perception/{subject}/prediction",
    m.HumanPrediction,
    STREAM,
    producers="perception",
    consumers="adaptation, bridge",
    rate="`prediction_rate_hz` (10 Hz default)",
    backpressure="newest per person; older than `prediction_max_age_s` ignored",
)
DEMONSTRATIONS: TopicSpec[m.Demonstration] = TopicSpec(
    "skills/demonstrations",
    m.Demonstration,
    EVENT,
    producers="users, tools",
    consumers="skills",
    rate="sporadic",
    backpressure="FIFO 1000",
)
ACTIVATION: TopicSpec[m.SkillActivation] = TopicSpec(
    "skills/{subject}/activation",
    m.SkillActivation,
    EVENT,
    producers="skills",
    consumers="bridge, demo",
    rate="~10 Hz while a motion unfolds",
    backpressure="callback",
)
DEMO_REQUEST: TopicSpec[m.DemonstrationRequest] = TopicSpec(
    "skills/{subject}/demo_request",
    m.DemonstrationRequest,
    EVENT,
    producers="skills",
    consumers="teacher console, bridge, `kobo skills record`",
    rate="per unknown motion",
    backpressure="callback",
)
DEMO_ACK: TopicSpec[m.DemonstrationAck] = TopicSpec(
    "skills/demonstration_ack",
    m.DemonstrationAck,
    EVENT,
    producers="skills",
    consumers="senders of demonstrations",
    rate="per demonstration received",
    backpressure="callback",
)
ROBOT_TRAJECTORY: TopicSpec[m.RobotTrajectory] = TopicSpec(
    "skills/robot_trajectory",
    m.RobotTrajectory,
    EVENT,
    producers="skills",
    consumers="bridge (adaptation takes task-space plans only)",
    rate="per recognised skill, then per re-conditioned revision (at most `replan_rate_hz`)",
    backpressure="callback",
)
ADAPTATION_PLAN: TopicSpec[m.RobotTrajectory] = TopicSpec(
    "adaptation/plan",
    m.RobotTrajectory,
    EVENT,
    producers="task drivers (demo refills), tools",
    consumers="adaptation",
    rate="per skill call",
    backpressure="newest",
)
ADAPTED_TRAJECTORY: TopicSpec[m.AdaptedTrajectory] = TopicSpec(
    "adaptation/trajectory",
    m.AdaptedTrajectory,
    STREAM,
    producers="adaptation",
    consumers="bridge, benchmarks",
    rate="every replan (each prediction, 20 Hz between them)",
    backpressure="newest",
)
PLAN_RESULT: TopicSpec[m.PlanResult] = TopicSpec(
    "adaptation/result",
    m.PlanResult,
    EVENT,
    producers="adaptation",
    consumers="learner, task drivers, bridge",
    rate="per plan",
    backpressure="callback",
)
LEARNER_PROPOSAL: TopicSpec[m.RLProposal] = TopicSpec(
    "learner/proposal",
    m.RLProposal,
    EVENT,
    producers="learner",
    consumers="teacher console, bridge",
    rate="per step, re-announced every `repeat_s` while open",
    backpressure="newest",
)
LEARNER_DECISION: TopicSpec[m.RLDecision] = TopicSpec(
    "learner/decision",
    m.RLDecision,
    EVENT,
    producers="learner",
    consumers="console, bridge",
    rate="per step",
    backpressure="FIFO",
)
LEARNER_FEEDBACK_WINDOW: TopicSpec[m.FeedbackWindow] = TopicSpec(
    "learner/feedback_window",
    m.FeedbackWindow,
    EVENT,
    producers="learner",
    consumers="console",
    rate="per step, re-announced while open",
    backpressure="newest",
)
LEARNER_EPISODE: TopicSpec[m.EpisodeResult] = TopicSpec(
    "learner/episode",
    m.EpisodeResult,
    EVENT,
    producers="learner",
    consumers="console, bridge",
    rate="per episode",
    backpressure="FIFO",
)
LEARNER_INPUT: TopicSpec[m.TeacherInput] = TopicSpec(
    "learner/input",
    m.TeacherInput,
    EVENT,
    producers="console, oracles",
    consumers="learner",
    rate="sporadic",
    backpressure="FIFO 1000",
)
LEARNER_INPUT_ERROR: TopicSpec[m.InputError] = TopicSpec(
    "learner/input_error",
    m.InputError,
    EVENT,
    producers="learner",
    consumers="console",
    rate="per rejected input",
    backpressure="FIFO",
)
EVERYTHING: TopicSpec[m.Message] = TopicSpec(
    "**",
    m.Message,
    EVENT,  # never published on: a subscription pattern
    producers="everything",
    consumers="bridge, `kobo demo` traffic counter",
    rate="all of the above",
    backpressure="FIFO 20 000 drained by one thread; decimated for Rerun",
)

SIM_STATUS: QueryableSpec[m.SimStatusRequest | m.SimReset | m.ControlRequest, m.SimStatus] = (
    QueryableSpec(
        "sim/status",
        m.SimStatusRequest | m.SimReset | m.ControlRequest,
        m.SimStatus,
        server="sim",
        purpose="status counters; `SimReset` resets the robot first; `ControlRequest` takes "
        "or releases control (one holder's commands execute)",
    )
)
SKILLS_LIBRARY: QueryableSpec[m.LibraryRequest, m.LibrarySummary] = QueryableSpec(
    "skills/library",
    m.LibraryRequest,
    m.LibrarySummary,
    server="skills",
    purpose="what the library holds",
)
SKILLS_TEACH: QueryableSpec[m.Demonstration, m.DemonstrationAck] = QueryableSpec(
    "skills/teach",
    m.Demonstration,
    m.DemonstrationAck,
    server="skills",
    purpose="submit a demonstration; the reply comes once it is durable in the log",
)
ADAPTATION_MODE: QueryableSpec[m.AdaptationModeRequest, m.AdaptationStatus] = QueryableSpec(
    "adaptation/mode",
    m.AdaptationModeRequest,
    m.AdaptationStatus,
    server="adaptation",
    purpose="the mode in force and counters; with `mode` set, switches it at run time",
)

TOPICS: tuple[TopicSpec[Any], ...] = (
    WRIST,
    JOINT_STATE,
    SIM_COMMAND,
    SIM_EXECUTED,
    SIM_CONTROL,
    SIM_EVENTS,
    GOALS,
    BELIEF,
    PREDICTION,
    DEMONSTRATIONS,
    ACTIVATION,
    DEMO_REQUEST,
    DEMO_ACK,
    ROBOT_TRAJECTORY,
    ADAPTATION_PLAN,
    ADAPTED_TRAJECTORY,
    PLAN_RESULT,
    LEARNER_PROPOSAL,
    LEARNER_DECISION,
    LEARNER_FEEDBACK_WINDOW,
    LEARNER_EPISODE,
    LEARNER_INPUT,
    LEARNER_INPUT_ERROR,
    EVERYTHING,
)
QUERYABLES: tuple[QueryableSpec[Any, Any], ...] = (
    SIM_STATUS,
    SKILLS_LIBRARY,
    SKILLS_TEACH,
    ADAPTATION_MODE,
)


@dataclass(frozen=True, slots=True)
class Keys:
    """The topics of one cell (one robot and the people next to it)."""

    cell: str = "lab"

    def __post_init__(self) -> None:
        check_chunk("cell", self.cell)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.cell}"

    @property
    def everything(self) -> Topic[m.Message]:
        """All data of the cell (liveliness tokens excluded by the verbatim ``@alive``)."""
        return EVERYTHING.bind(self.prefix)

    # --- mocap -------------------------------------------------------------------------
    def wrist(self, subject: str) -> Topic[m.WristPose]:
        return WRIST.bind(self.prefix, subject)

    @property
    def wrist_any(self) -> Topic[m.WristPose]:
        return WRIST.pattern(self.prefix)

    # --- sim ---------------------------------------------------------------------------
    @property
    def sim_joint_state(self) -> Topic[m.JointState]:
        return JOINT_STATE.bind(self.prefix)

    @property
    def sim_command(self) -> Topic[m.SimCommand]:
        return SIM_COMMAND.bind(self.prefix)

    @property
    def sim_executed(self) -> Topic[m.ExecutedCommand]:
        return SIM_EXECUTED.bind(self.prefix)

    @property
    def sim_events(self) -> Topic[m.TaskEvent]:
        return SIM_EVENTS.bind(self.prefix)

    @property
    def sim_control(self) -> Topic[m.ControlState]:
        return SIM_CONTROL.bind(self.prefix)

    @property
    def sim_status(
        self,
    ) -> Queryable[m.SimStatusRequest | m.SimReset | m.ControlRequest, m.SimStatus]:
        return SIM_STATUS.bind(self.prefix)

    # --- perception --------------------------------------------------------------------
    def goals(self, subject: str) -> Topic[m.GoalModel]:
        return GOALS.bind(self.prefix, subject)

    def belief(self, subject: str) -> Topic[m.GoalBelief]:
        return BELIEF.bind(self.prefix, subject)

    def prediction(self, subject: str) -> Topic[m.HumanPrediction]:
        return PREDICTION.bind(self.prefix, subject)

    @property
    def prediction_any(self) -> Topic[m.HumanPrediction]:
        return PREDICTION.pattern(self.prefix)

    # --- skills ------------------------------------------------------------------------
    @property
    def demonstrations(self) -> Topic[m.Demonstration]:
        return DEMONSTRATIONS.bind(self.prefix)

    def activation(self, subject: str) -> Topic[m.SkillActivation]:
        return ACTIVATION.bind(self.prefix, subject)

    @property
    def activation_any(self) -> Topic[m.SkillActivation]:
        return ACTIVATION.pattern(self.prefix)

    def demo_request(self, subject: str) -> Topic[m.DemonstrationRequest]:
        return DEMO_REQUEST.bind(self.prefix, subject)

    @property
    def demo_request_any(self) -> Topic[m.DemonstrationRequest]:
        return DEMO_REQUEST.pattern(self.prefix)

    @property
    def demonstration_ack(self) -> Topic[m.DemonstrationAck]:
        return DEMO_ACK.bind(self.prefix)

    @property
    def skills_teach(self) -> Queryable[m.Demonstration, m.DemonstrationAck]:
        return SKILLS_TEACH.bind(self.prefix)

    @property
    def robot_trajectory(self) -> Topic[m.RobotTrajectory]:
        return ROBOT_TRAJECTORY.bind(self.prefix)

    @property
    def skills_library(self) -> Queryable[m.LibraryRequest, m.LibrarySummary]:
        return SKILLS_LIBRARY.bind(self.prefix)

    # --- adaptation --------------------------------------------------------------------
    @property
    def adaptation_plan(self) -> Topic[m.RobotTrajectory]:
        return ADAPTATION_PLAN.bind(self.prefix)

    @property
    def adapted_trajectory(self) -> Topic[m.AdaptedTrajectory]:
        return ADAPTED_TRAJECTORY.bind(self.prefix)

    @property
    def plan_result(self) -> Topic[m.PlanResult]:
        return PLAN_RESULT.bind(self.prefix)

    @property
    def adaptation_mode(self) -> Queryable[m.AdaptationModeRequest, m.AdaptationStatus]:
        return ADAPTATION_MODE.bind(self.prefix)

    # --- learner -----------------------------------------------------------------------
    @property
    def learner_proposal(self) -> Topic[m.RLProposal]:
        return LEARNER_PROPOSAL.bind(self.prefix)

    @property
    def learner_decision(self) -> Topic[m.RLDecision]:
        return LEARNER_DECISION.bind(self.prefix)

    @property
    def learner_feedback_window(self) -> Topic[m.FeedbackWindow]:
        return LEARNER_FEEDBACK_WINDOW.bind(self.prefix)

    @property
    def learner_episode(self) -> Topic[m.EpisodeResult]:
        return LEARNER_EPISODE.bind(self.prefix)

    @property
    def learner_input(self) -> Topic[m.TeacherInput]:
        return LEARNER_INPUT.bind(self.prefix)

    @property
    def learner_input_error(self) -> Topic[m.InputError]:
        return LEARNER_INPUT_ERROR.bind(self.prefix)

    # --- health ------------------------------------------------------------------------
    def alive(self, service: str) -> str:
        """Liveliness token key of ``service`` (not a topic: tokens carry no messages)."""
        return f"{self.prefix}/@alive/{check_chunk('service', service)}"

    @property
    def alive_any(self) -> str:
        return f"{self.prefix}/@alive/*"


def subject_of(key: str) -> str:
    """The ``<subject>`` chunk of a per-subject key (``kobo/<cell>/<area>/<subject>/...``)."""
    parts = key.split("/")
    if len(parts) < 5 or parts[0] != ROOT:
        raise ValueError(f"{key!r} is not a per-subject Kobo key")
    return parts[3]


def _type_name(message: Any) -> str:
    if message == m.Message:
        return "`Message` (every type)"
    members = getattr(message, "__args__", None) or (message,)
    names = ", ".join(f"`{t.__name__}`" for t in members)
    return f"`SimCommand` ({names})" if message == m.SimCommand else names


def key_table() -> str:
    """The markdown key table of ``docs/architecture.md``, from the declarations."""
    rows = [
        "| key | type | producer → consumers | rate | delivery | backpressure |",
        "|---|---|---|---|---|---|",
    ]
    for spec in TOPICS:
        path = spec.path.replace("{subject}", "<subject>")
        delivery = "subscription only" if spec is EVERYTHING else spec.delivery.describe()
        rows.append(
            f"| `kobo/<cell>/{path}` | {_type_name(spec.message)} | "
            f"{spec.producers} → {spec.consumers} | {spec.rate} | {delivery} | "
            f"{spec.backpressure} |"
        )
    for q in QUERYABLES:
        rows.append(
            f"| `kobo/<cell>/{q.path}` | queryable {_type_name(q.request)} → "
            f"{_type_name(q.reply)} | {q.server} | on request | — | {q.purpose} |"
        )
    rows.append(
        "| `kobo/<cell>/@alive/<service>` | liveliness token | every service | while up | — | "
        "history on watch |"
    )
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    sys.stdout.write(key_table())
