"""Every payload that crosses the bus, as frozen, tagged, versioned msgspec Structs.

Wire format: MessagePack. Each Struct carries a tag ``<name>@<version>`` in the field
``type``, so a decoder for one type rejects every other type, and a decoder for a union
(e.g. :data:`SimCommand`) dispatches on it. Schema evolution: a new field always gets a
default; an incompatible change bumps the version in the tag.

Arrays travel as :class:`NDArray` (raw bytes + dtype + shape): msgspec does not take numpy
arrays, and bytes are ~15x faster to encode than lists. Shapes are documented per field with
``T`` samples, ``K`` components/goals, ``M`` particles, ``S`` prediction steps.

Times: ``*_s`` are seconds. ``stamp_s`` is the producer's clock (mocap or wall time,
``time.time()``); ``sim_time_s`` is the simulator's clock. Positions are metres in the robot
base frame, joint angles radians, quaternions ``(w, x, y, z)``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypeVar, get_args

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.limits import (
    MAX_PAYLOAD_BYTES,
    Count,
    Details,
    Distance,
    Ids,
    Int,
    Joints,
    Name,
    Names,
    NonNegative,
    OptionalSubject,
    Quat,
    Real,
    SignedDistance,
    Stamp,
    Subject,
    Text,
    Vec3,
    Vector,
    check_arrays,
    shape,
)

__all__ = [
    "ADAPTATION_MODES",
    "ActivationState",
    "AdaptationMode",
    "AdaptationModeRequest",
    "AdaptationStatus",
    "AdaptedTrajectory",
    "ControlRequest",
    "ControlState",
    "DecisionSource",
    "Demonstration",
    "DemonstrationAck",
    "DemonstrationRequest",
    "EpisodeOutcome",
    "EpisodeResult",
    "ExecutedCommand",
    "FeedbackWindow",
    "GoalBelief",
    "GoalModel",
    "HumanPrediction",
    "InputError",
    "JointState",
    "JointTarget",
    "JointTrajectory",
    "LibraryRequest",
    "LibrarySummary",
    "Message",
    "NDArray",
    "PlanOutcome",
    "PlanResult",
    "RLDecision",
    "RLProposal",
    "RobotTrajectory",
    "SimCommand",
    "SimReset",
    "SimStatus",
    "SimStatusRequest",
    "SimStop",
    "SkillActivation",
    "TaskEvent",
    "TaskTarget",
    "TaskTrajectory",
    "TeacherInput",
    "TeacherInputKind",
    "WristPose",
    "decode",
    "encode",
]


# Vocabularies named once; ``typing.get_args`` lists their values (CLI choices, checks).
AdaptationMode = Literal["none", "spatial", "temporal", "combined"]  # thesis 3.2.1-3.2.2
ActivationState = Literal["observing", "skill", "unknown", "done"]
TeacherInputKind = Literal[
    "suggest", "reject", "dont_know", "feedback", "accept", "refuse", "modify_state"
]
DecisionSource = Literal["robot", "human", "robot_questioned", "random"]  # who chose (eq. 4.1)
EpisodeOutcome = Literal["success", "failure", "max_steps"]
PlanOutcome = Literal["done", "failed", "superseded", "stopped"]
ADAPTATION_MODES: tuple[AdaptationMode, ...] = get_args(AdaptationMode)


class NDArray(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    """A numpy array as raw bytes (C order), its dtype string and its shape."""

    data: Annotated[bytes, msgspec.Meta(max_length=MAX_PAYLOAD_BYTES)]
    dtype: Annotated[str, msgspec.Meta(max_length=16)]
    shape: Annotated[
        tuple[Annotated[int, msgspec.Meta(ge=0, le=2**31)], ...], msgspec.Meta(max_length=8)
    ]

    @classmethod
    def of(cls, array: npt.ArrayLike, dtype: npt.DTypeLike = np.float64) -> NDArray:
        a = np.ascontiguousarray(array, dtype=dtype)
        return cls(data=a.tobytes(), dtype=a.dtype.str, shape=tuple(a.shape))

    def to_numpy(self) -> npt.NDArray[Any]:
        """A read-only view of the payload.

        Raises ValueError when bytes and shape disagree or the dtype is not a numeric one
        (bool, int, uint, float): numpy would raise TypeError for an unknown dtype string,
        which consumers that catch ValueError for bad payloads would not expect.
        """
        try:
            dtype = np.dtype(self.dtype)
        except TypeError as exc:
            raise ValueError(f"NDArray dtype {self.dtype!r} is not a numpy dtype") from exc
        if dtype.kind not in "biuf":
            raise ValueError(f"NDArray dtype {self.dtype!r} is not numeric")
        a = np.frombuffer(self.data, dtype=dtype)
        expected = int(np.prod(self.shape)) if self.shape else 1
        if a.size != expected:
            raise ValueError(f"NDArray has {a.size} elements but shape {self.shape}")
        return a.reshape(self.shape)


class _Msg(msgspec.Struct, frozen=True, kw_only=True, tag_field="type"):
    """Base of every tagged message.

    Every field declares its limits (:mod:`kobo.common.limits`: scalar aliases, bounded
    tuples, ``Annotated[NDArray, shape(...)]``), enforced by :func:`decode` (msgspec checks
    the scalars, :func:`~kobo.common.limits.check_arrays` the arrays). Construction does not
    check them, as msgspec does not: tests may build bad messages to send.
    """


# --- mocap ---------------------------------------------------------------------------------
class WristPose(_Msg, frozen=True, kw_only=True, tag="wrist_pose@1"):
    """One motion-capture sample of a person's wrist."""

    subject: Subject
    stamp_s: Stamp  # sample time on the mocap clock
    position_m: Vec3
    orientation_wxyz: Quat | None = None
    seq: Count = 0  # per-subject sample counter (gaps reveal drops)
    # Optional further markers of the same arm (real mocap with more markers, or generated):
    # when absent, consumers fit a two-link arm from a fixed shoulder (issue 10).
    elbow_m: Vec3 | None = None
    shoulder_m: Vec3 | None = None


# --- sim -----------------------------------------------------------------------------------
class JointState(_Msg, frozen=True, kw_only=True, tag="joint_state@1"):
    """State of the simulated Panda."""

    sim_time_s: Stamp
    stamp_s: Stamp  # wall clock when published
    position_rad: Joints  # (7,)
    velocity_rad_s: Joints  # (7,)
    acceleration_rad_s2: Joints = ()  # (7,) commanded by ruckig
    ee_position_m: Vec3 = (0.0, 0.0, 0.0)
    ee_orientation_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    mode: Name = "idle"  # idle | joint | task | braking
    command_id: Int = 0  # id of the command being executed (0: none)


class JointTarget(_Msg, frozen=True, kw_only=True, tag="joint_target@1"):
    """Move to one joint configuration (jerk-limited by ruckig)."""

    position_rad: Joints  # (7,)
    command_id: Int = 0


class JointTrajectory(_Msg, frozen=True, kw_only=True, tag="joint_trajectory@1"):
    """Follow timed joint samples; times are relative to reception by the sim."""

    times_s: Annotated[NDArray, shape("T")]  # (T,) increasing, from 0
    positions_rad: Annotated[NDArray, shape("T", 7)]  # (T, 7)
    stale_after_s: NonNegative = 0.0  # brake if no newer command arrives in time; 0: never
    command_id: Int = 0
    plan_id: Int = 0  # the robot motion this command executes (0: none)
    revision: Count = 0  # re-conditioned versions of the same plan count up from 0


class TaskTarget(_Msg, frozen=True, kw_only=True, tag="task_target@1"):
    """Move the end effector to a position (and optional orientation) through IK."""

    position_m: Vec3
    orientation_wxyz: Quat | None = None
    command_id: Int = 0


class TaskTrajectory(_Msg, frozen=True, kw_only=True, tag="task_trajectory@1"):
    """Follow timed end-effector positions through damped-least-squares IK."""

    times_s: Annotated[NDArray, shape("T")]  # (T,) increasing, from 0
    positions_m: Annotated[NDArray, shape("T", 3)]  # (T, 3)
    orientations_wxyz: Annotated[NDArray, shape("T", 4)] | None = None  # (T, 4)
    stale_after_s: NonNegative = 0.0
    command_id: Int = 0


class SimStop(_Msg, frozen=True, kw_only=True, tag="sim_stop@1"):
    """Brake to rest within the jerk limits and hold."""

    command_id: Int = 0


SimCommand = JointTarget | JointTrajectory | TaskTarget | TaskTrajectory | SimStop


class ExecutedCommand(_Msg, frozen=True, kw_only=True, tag="executed_command@1"):
    """What the sim actually executes after validation and clipping (lerobot's send_action)."""

    command_id: Int
    kind: Name
    clipped: bool
    detail: Text = ""
    sim_time_s: Stamp = 0.0
    source: Name = ""  # the service that sent the command (the control holder)


class SimStatusRequest(_Msg, frozen=True, kw_only=True, tag="sim_status_request@1"):
    pass


class SimReset(_Msg, frozen=True, kw_only=True, tag="sim_reset@1"):
    """Reset the sim to a configuration (default: the home pose)."""

    position_rad: Joints | None = None


class SimStatus(_Msg, frozen=True, kw_only=True, tag="sim_status@1"):
    sim_time_s: Stamp
    real_time_factor: NonNegative
    mode: Name
    commands_accepted: Count
    commands_rejected: Count
    targets_clipped: Count
    watchdog_brakes: Count
    position_rad: Joints = ()
    commands_malformed: Count = 0  # payloads on the command key that failed to decode
    sim_time_dropped_s: NonNegative = 0.0  # backlog given up after stalls (catch-up cap)
    control_holder: Name = ""  # who commands the robot ("": nobody holds control)
    commands_refused: Count = 0  # commands not executed because their sender lacks control
    # physics steps whose measured motion exceeded Franka's limits (should stay 0)
    velocity_violations: Count = 0
    acceleration_violations: Count = 0
    position_violations: Count = 0


class ControlRequest(_Msg, frozen=True, kw_only=True, tag="control_request@1"):
    """Take (or release) control of the robot: one holder's commands execute at a time.

    Sent to ``sim/status``; the reply is the :class:`SimStatus` after the request, whose
    ``control_holder`` says whether it was granted. ``force`` takes control from another
    holder (an operator).
    """

    holder: Name  # the service name of the requester (its Bus's service)
    take: bool = True  # False: release (only the holder, or ``force``)
    force: bool = False


class ControlState(_Msg, frozen=True, kw_only=True, tag="control_state@1"):
    """Who commands the robot now, published by the sim on every change (and periodically)."""

    holder: Name  # "" when free
    stamp_s: Stamp
    sim_time_s: Stamp = 0.0
    previous: Name = ""
    reason: Text = ""  # "taken", "released", "forced", "lease expired", "holder gone"


class TaskEvent(_Msg, frozen=True, kw_only=True, tag="task_event@1"):
    """Something that happened in the task (a piece delivered, an object grasped, ...)."""

    name: Name
    stamp_s: Stamp
    source: Name = ""
    detail: Details = msgspec.field(default_factory=dict)


# --- perception ----------------------------------------------------------------------------
class GoalModel(_Msg, frozen=True, kw_only=True, tag="goal_model@1"):
    """Incremental GMM over zero-velocity points (thesis eq. 3.9-3.11)."""

    subject: Subject
    stamp_s: Stamp
    means_m: Annotated[NDArray, shape("K", 3)]  # (K, 3)
    covariances_m2: Annotated[NDArray, shape("K", 3, 3)]  # (K, 3, 3)
    supports: Annotated[NDArray, shape("K")]  # (K,) number of zero-velocity points absorbed
    goal_ids: Ids = ()  # (K,) stable ids across updates


class GoalBelief(_Msg, frozen=True, kw_only=True, tag="goal_belief@1"):
    """Posterior over the goal the person is reaching for (eq. 3.12-3.13)."""

    subject: Subject
    stamp_s: Stamp
    probabilities: Annotated[NDArray, shape("K")]  # (K,) sums to 1
    goal_ids: Ids = ()
    most_likely: Int = -1  # goal id, -1 when no goal is known
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)
    at_goal: Int = -1  # goal id the wrist rests at, -1 when moving


class HumanPrediction(_Msg, frozen=True, kw_only=True, tag="human_prediction@1"):
    """M particles of the wrist rolled S steps ahead (eq. 3.14-3.15)."""

    subject: Subject
    stamp_s: Stamp
    times_s: Annotated[NDArray, shape("S")]  # (S,) absolute stamps of the predicted steps
    particles_m: Annotated[NDArray, shape("M", "S", 3)]  # (M, S, 3)


# --- skills --------------------------------------------------------------------------------
class Demonstration(_Msg, frozen=True, kw_only=True, tag="demonstration@1"):
    """One coupled demonstration: an observed agent (human) and a controlled one (robot)."""

    demo_id: Text
    times_s: Annotated[NDArray, shape("T")]  # (T,)
    human: Annotated[NDArray, shape("T", "Dh")]  # (T, Dh)
    human_columns: Names  # (Dh,) e.g. ("x", "y", "z")
    robot: Annotated[NDArray, shape("T", "Dr")] | None = None  # (T, Dr)
    robot_columns: Names = ()  # (Dr,) e.g. ("q1", ..., "q7")
    subject: OptionalSubject = ""


class SkillActivation(_Msg, frozen=True, kw_only=True, tag="skill_activation@1"):
    """Which skill an unfolding motion belongs to (eq. 2.13), or that none explains it."""

    subject: Subject
    stamp_s: Stamp
    state: ActivationState
    skill_id: Int = -1
    responsibilities: Annotated[NDArray, shape("K")] | None = None  # (K,)
    phase: Real = 0.0  # estimated phase of the last observed sample, in [0, 1]
    observed_samples: Count = 0


class DemonstrationRequest(_Msg, frozen=True, kw_only=True, tag="demonstration_request@1"):
    """A motion no skill explains ended: "I don't know this one -- show me" (thesis 2.2.3)."""

    subject: Subject
    stamp_s: Stamp  # when the request was made
    motion_start_s: Stamp  # mocap stamps of the unknown motion
    motion_end_s: Stamp
    novelty: Annotated[NDArray, shape("K")] | None = (
        None  # (K,) per component, how far the motion lies outside it
    )
    threshold: Real = 0.0  # the novelty threshold it exceeded everywhere


class DemonstrationAck(_Msg, frozen=True, kw_only=True, tag="demonstration_ack@1"):
    """A demonstration's receipt: accepted only once it is durable in the skills log."""

    demo_id: Text
    accepted: bool
    sequence: Count = 0  # its write-ahead log sequence number (0 when refused)
    error: Text = ""  # why it was refused (one line)


class RobotTrajectory(_Msg, frozen=True, kw_only=True, tag="robot_trajectory@1"):
    """A planned robot motion: joint space (Dr = 7) or task space (Dr = 3)."""

    source: Name  # e.g. "skills", "learner"
    space: Literal["joint", "task"]
    times_s: Annotated[NDArray, shape("T")]  # (T,) relative to stamp_s
    positions: Annotated[NDArray, shape("T", "D")]  # (T, Dr)
    stamp_s: Stamp = 0.0
    skill_id: Int = -1
    subject: OptionalSubject = ""
    plan_id: Int = 0
    revision: Count = 0  # re-conditioned versions of the same plan count up from 0
    skill: Name = ""  # name of a learned task-space skill to execute instead of the samples


class LibraryRequest(_Msg, frozen=True, kw_only=True, tag="library_request@1"):
    pass


class LibrarySummary(_Msg, frozen=True, kw_only=True, tag="library_summary@1"):
    components: Count
    demonstrations: Count
    supports: Vector = ()  # (K,) s_k
    ages: Ids = ()  # (K,) v_k
    path: Text = ""


# --- adaptation ----------------------------------------------------------------------------
class AdaptedTrajectory(_Msg, frozen=True, kw_only=True, tag="adapted_trajectory@1"):
    """The adapted task-space plan sent on to the sim, with how it was obtained."""

    stamp_s: Stamp
    mode: AdaptationMode
    times_s: Annotated[NDArray, shape("T")]  # (T,) relative to stamp_s
    positions_m: Annotated[NDArray, shape("T", 3)]  # (T, 3)
    phase: Real = 0.0  # current phase z
    phase_velocity: Real = 1.0  # dz/dt relative to nominal (eq. 3.4)
    min_predicted_distance_m: SignedDistance = float("inf")  # < 0: the bodies overlap
    solve_time_ms: NonNegative = 0.0
    feasible: bool = True
    fallback: Name = ""  # "", "temporal", "stop"
    plan_id: Int = 0
    prediction_stamp_s: Stamp = 0.0  # stamp_s of the newest HumanPrediction used (0: none)
    min_separation_m: SignedDistance = float("inf")  # body-to-body clearance now (< 0: contact)
    protective_distance_m: Distance = 0.0  # ISO/TS 15066 S_p now (0: not computed)
    safety: Text = ""  # why the robot is slowed or stopped for safety ("" when it is not)
    reason: Text = ""  # why no deformation was found ("" when one was, or none was sought)
    # the replan's own CPU time (solve_time_ms is wall: the rest was waiting for a core/GIL)
    cpu_time_ms: NonNegative = 0.0
    # the TaskTrajectory on sim/command that carried this plan to the robot (0: none); it
    # went out before this message, which adds min_predicted_distance_m computed after it
    command_id: Int = 0


class PlanResult(_Msg, frozen=True, kw_only=True, tag="plan_result@1"):
    """How a plan sent to the adaptation service ended."""

    plan_id: Int
    outcome: PlanOutcome
    stamp_s: Stamp
    skill: Name = ""
    reason: Text = ""  # e.g. "unknown skill 'pick'", "perception lost", "replaced by plan 12"
    duration_s: NonNegative = 0.0  # from the first command to the end


class AdaptationModeRequest(_Msg, frozen=True, kw_only=True, tag="adaptation_mode_request@1"):
    """Query the adaptation service; with ``mode`` set, switch to it first (run time)."""

    mode: AdaptationMode | None = None


class AdaptationStatus(_Msg, frozen=True, kw_only=True, tag="adaptation_status@1"):
    """Reply of the adaptation queryable: the mode in force and counters."""

    mode: AdaptationMode
    plans_received: Count = 0
    replans: Count = 0
    infeasible_replans: Count = 0
    active_plan_id: Int = -1  # -1: no motion being executed
    phase: Real = 0.0
    last_solve_time_ms: NonNegative = 0.0


# --- learner -------------------------------------------------------------------------------
class RLProposal(_Msg, frozen=True, kw_only=True, tag="rl_proposal@1"):
    """The robot's proposed next action before execution (thesis Alg. 2)."""

    episode: Int
    step: Int
    state: Int
    state_description: Details
    available_actions: Ids
    action_names: Names
    proposed_action: Int
    q_values: Vector
    advice_values: Vector
    confidence: Real  # self-confidence beta
    reason: Text
    deadline_s: Stamp  # wall-clock time the advice window closes
    stamp_s: Stamp = 0.0
    # "advice": a_pi awaits advice; "question": the robot doubts the teacher's suggestion
    # (Alg. 2 line 15) and waits for accept / refuse until deadline_s
    phase: Literal["advice", "question"] = "advice"
    question: Text = ""  # "I am not sure if it is a good idea to do ... Is that okay?"
    suggested_action: Int = -1  # the teacher's a_h being questioned
    robot_actions: Ids = ()  # argmax_a Q(s, a), offered instead
    task: Name = ""  # "kitchen" | "sorting"


class TeacherInput(_Msg, frozen=True, kw_only=True, tag="teacher_input@1"):
    """What a person (or an oracle) tells the learner."""

    kind: TeacherInputKind
    episode: Int
    step: Int
    action: Int = -1  # for suggest; for accept: which of the offered robot_actions (optional)
    feedback: Int = 0  # +1, 0, -1 for feedback
    teacher: Name = ""
    state: Int = -1  # for modify_state: s_h of eq. 4.5, applied after the current step


class InputError(_Msg, frozen=True, kw_only=True, tag="input_error@1"):
    """Why a teacher input was not taken (Q and A unchanged)."""

    message: Text
    stamp_s: Stamp
    episode: Int = -1
    step: Int = -1


class RLDecision(_Msg, frozen=True, kw_only=True, tag="rl_decision@1"):
    """The action actually executed and who chose it (eq. 4.1)."""

    episode: Int
    step: Int
    state: Int
    action: Int
    action_name: Name
    source: DecisionSource
    reason: Text
    reward: Real = 0.0
    next_state: Int = -1
    stamp_s: Stamp = 0.0
    robot_message: Text = ""  # e.g. "I am not sure ... I think it is better to do ..."


class FeedbackWindow(_Msg, frozen=True, kw_only=True, tag="feedback_window@1"):
    episode: Int
    step: Int
    action: Int
    open: bool
    deadline_s: Stamp = 0.0
    action_name: Name = ""
    feedback: Int = 0  # when closing: the f_h taken (0 also when none came)


class EpisodeResult(_Msg, frozen=True, kw_only=True, tag="episode_result@1"):
    episode: Int
    total_reward: Real
    steps: Count
    outcome: EpisodeOutcome
    confidence: Real = 0.0
    stamp_s: Stamp = 0.0


Message = (
    WristPose
    | JointState
    | JointTarget
    | JointTrajectory
    | TaskTarget
    | TaskTrajectory
    | SimStop
    | ExecutedCommand
    | SimStatusRequest
    | SimReset
    | SimStatus
    | ControlRequest
    | ControlState
    | TaskEvent
    | GoalModel
    | GoalBelief
    | HumanPrediction
    | Demonstration
    | SkillActivation
    | DemonstrationRequest
    | DemonstrationAck
    | RobotTrajectory
    | LibraryRequest
    | LibrarySummary
    | AdaptedTrajectory
    | PlanResult
    | AdaptationModeRequest
    | AdaptationStatus
    | RLProposal
    | TeacherInput
    | InputError
    | RLDecision
    | FeedbackWindow
    | EpisodeResult
)

T = TypeVar("T")

_encoder = msgspec.msgpack.Encoder()
_decoders: dict[Any, msgspec.msgpack.Decoder[Any]] = {}


def encode(message: msgspec.Struct) -> bytes:
    """MessagePack bytes of a message."""
    return _encoder.encode(message)


def decode(data: bytes | memoryview, message_type: type[T]) -> T:
    """Decode and validate; raises msgspec.ValidationError / DecodeError on bad input.

    ``message_type`` may be a single Struct or a union of tagged Structs. Validation covers
    the limits every type declares (:mod:`kobo.common.limits`), arrays included.
    """
    decoder = _decoders.get(message_type)
    if decoder is None:
        decoder = _decoders[message_type] = msgspec.msgpack.Decoder(message_type)
    message = decoder.decode(data)
    if isinstance(message, _Msg):
        try:
            check_arrays(message)
        except ValueError as exc:
            raise msgspec.ValidationError(f"{type(message).__name__}: {exc}") from exc
    return message  # type: ignore[no-any-return]
