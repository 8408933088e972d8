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

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]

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

    data: bytes
    dtype: str
    shape: tuple[int, ...]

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
    """Base of every tagged message."""


# --- mocap ---------------------------------------------------------------------------------
class WristPose(_Msg, frozen=True, kw_only=True, tag="wrist_pose@1"):
    """One motion-capture sample of a person's wrist."""

    subject: str
    stamp_s: float  # sample time on the mocap clock
    position_m: Vec3
    orientation_wxyz: Quat | None = None
    seq: int = 0  # per-subject sample counter (gaps reveal drops)
    # Optional further markers of the same arm (real mocap with more markers, or generated):
    # when absent, consumers fit a two-link arm from a fixed shoulder (issue 10).
    elbow_m: Vec3 | None = None
    shoulder_m: Vec3 | None = None


# --- sim -----------------------------------------------------------------------------------
class JointState(_Msg, frozen=True, kw_only=True, tag="joint_state@1"):
    """State of the simulated Panda."""

    sim_time_s: float
    stamp_s: float  # wall clock when published
    position_rad: tuple[float, ...]  # (7,)
    velocity_rad_s: tuple[float, ...]  # (7,)
    acceleration_rad_s2: tuple[float, ...] = ()  # (7,) commanded by ruckig
    ee_position_m: Vec3 = (0.0, 0.0, 0.0)
    ee_orientation_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)
    mode: str = "idle"  # idle | joint | task | braking
    command_id: int = 0  # id of the command being executed (0: none)


class JointTarget(_Msg, frozen=True, kw_only=True, tag="joint_target@1"):
    """Move to one joint configuration (jerk-limited by ruckig)."""

    position_rad: tuple[float, ...]  # (7,)
    command_id: int = 0


class JointTrajectory(_Msg, frozen=True, kw_only=True, tag="joint_trajectory@1"):
    """Follow timed joint samples; times are relative to reception by the sim."""

    times_s: NDArray  # (T,) increasing, from 0
    positions_rad: NDArray  # (T, 7)
    stale_after_s: NonNegative = 0.0  # brake if no newer command arrives in time; 0: never
    command_id: int = 0
    plan_id: int = 0  # the robot motion this command executes (0: none)
    revision: int = 0  # re-conditioned versions of the same plan count up from 0


class TaskTarget(_Msg, frozen=True, kw_only=True, tag="task_target@1"):
    """Move the end effector to a position (and optional orientation) through IK."""

    position_m: Vec3
    orientation_wxyz: Quat | None = None
    command_id: int = 0


class TaskTrajectory(_Msg, frozen=True, kw_only=True, tag="task_trajectory@1"):
    """Follow timed end-effector positions through damped-least-squares IK."""

    times_s: NDArray  # (T,) increasing, from 0
    positions_m: NDArray  # (T, 3)
    orientations_wxyz: NDArray | None = None  # (T, 4)
    stale_after_s: NonNegative = 0.0
    command_id: int = 0


class SimStop(_Msg, frozen=True, kw_only=True, tag="sim_stop@1"):
    """Brake to rest within the jerk limits and hold."""

    command_id: int = 0


SimCommand = JointTarget | JointTrajectory | TaskTarget | TaskTrajectory | SimStop


class ExecutedCommand(_Msg, frozen=True, kw_only=True, tag="executed_command@1"):
    """What the sim actually executes after validation and clipping (lerobot's send_action)."""

    command_id: int
    kind: str
    clipped: bool
    detail: str = ""
    sim_time_s: float = 0.0
    source: str = ""  # the service that sent the command (the control holder)


class SimStatusRequest(_Msg, frozen=True, kw_only=True, tag="sim_status_request@1"):
    pass


class SimReset(_Msg, frozen=True, kw_only=True, tag="sim_reset@1"):
    """Reset the sim to a configuration (default: the home pose)."""

    position_rad: tuple[float, ...] | None = None


class SimStatus(_Msg, frozen=True, kw_only=True, tag="sim_status@1"):
    sim_time_s: float
    real_time_factor: float
    mode: str
    commands_accepted: int
    commands_rejected: int
    targets_clipped: int
    watchdog_brakes: int
    position_rad: tuple[float, ...] = ()
    commands_malformed: int = 0  # payloads on the command key that failed to decode
    sim_time_dropped_s: float = 0.0  # backlog given up after stalls (catch-up cap)
    control_holder: str = ""  # who commands the robot ("": nobody holds control)
    commands_refused: int = 0  # commands not executed because their sender lacks control


class ControlRequest(_Msg, frozen=True, kw_only=True, tag="control_request@1"):
    """Take (or release) control of the robot: one holder's commands execute at a time.

    Sent to ``sim/status``; the reply is the :class:`SimStatus` after the request, whose
    ``control_holder`` says whether it was granted. ``force`` takes control from another
    holder (an operator).
    """

    holder: str  # the service name of the requester (its Bus's service)
    take: bool = True  # False: release (only the holder, or ``force``)
    force: bool = False


class ControlState(_Msg, frozen=True, kw_only=True, tag="control_state@1"):
    """Who commands the robot now, published by the sim on every change (and periodically)."""

    holder: str  # "" when free
    stamp_s: float
    sim_time_s: float = 0.0
    previous: str = ""
    reason: str = ""  # "taken", "released", "forced", "lease expired", "holder gone"


class TaskEvent(_Msg, frozen=True, kw_only=True, tag="task_event@1"):
    """Something that happened in the task (a piece delivered, an object grasped, ...)."""

    name: str
    stamp_s: float
    source: str = ""
    detail: dict[str, str] = msgspec.field(default_factory=dict)


# --- perception ----------------------------------------------------------------------------
class GoalModel(_Msg, frozen=True, kw_only=True, tag="goal_model@1"):
    """Incremental GMM over zero-velocity points (thesis eq. 3.9-3.11)."""

    subject: str
    stamp_s: float
    means_m: NDArray  # (K, 3)
    covariances_m2: NDArray  # (K, 3, 3)
    supports: NDArray  # (K,) number of zero-velocity points absorbed
    goal_ids: tuple[int, ...] = ()  # (K,) stable ids across updates


class GoalBelief(_Msg, frozen=True, kw_only=True, tag="goal_belief@1"):
    """Posterior over the goal the person is reaching for (eq. 3.12-3.13)."""

    subject: str
    stamp_s: float
    probabilities: NDArray  # (K,) sums to 1
    goal_ids: tuple[int, ...] = ()
    most_likely: int = -1  # goal id, -1 when no goal is known
    velocity_m_s: Vec3 = (0.0, 0.0, 0.0)
    at_goal: int = -1  # goal id the wrist rests at, -1 when moving


class HumanPrediction(_Msg, frozen=True, kw_only=True, tag="human_prediction@1"):
    """M particles of the wrist rolled S steps ahead (eq. 3.14-3.15)."""

    subject: str
    stamp_s: float
    times_s: NDArray  # (S,) absolute stamps of the predicted steps
    particles_m: NDArray  # (M, S, 3)


# --- skills --------------------------------------------------------------------------------
class Demonstration(_Msg, frozen=True, kw_only=True, tag="demonstration@1"):
    """One coupled demonstration: an observed agent (human) and a controlled one (robot)."""

    demo_id: str
    times_s: NDArray  # (T,)
    human: NDArray  # (T, Dh)
    human_columns: tuple[str, ...]  # (Dh,) e.g. ("x", "y", "z")
    robot: NDArray | None = None  # (T, Dr)
    robot_columns: tuple[str, ...] = ()  # (Dr,) e.g. ("q1", ..., "q7")
    subject: str = ""


class SkillActivation(_Msg, frozen=True, kw_only=True, tag="skill_activation@1"):
    """Which skill an unfolding motion belongs to (eq. 2.13), or that none explains it."""

    subject: str
    stamp_s: float
    state: ActivationState
    skill_id: int = -1
    responsibilities: NDArray | None = None  # (K,)
    phase: float = 0.0  # estimated phase of the last observed sample, in [0, 1]
    observed_samples: int = 0


class DemonstrationRequest(_Msg, frozen=True, kw_only=True, tag="demonstration_request@1"):
    """A motion no skill explains ended: "I don't know this one -- show me" (thesis 2.2.3)."""

    subject: str
    stamp_s: float  # when the request was made
    motion_start_s: float  # mocap stamps of the unknown motion
    motion_end_s: float
    novelty: NDArray | None = None  # (K,) per component, how far the motion lies outside it
    threshold: float = 0.0  # the novelty threshold it exceeded everywhere


class RobotTrajectory(_Msg, frozen=True, kw_only=True, tag="robot_trajectory@1"):
    """A planned robot motion: joint space (Dr = 7) or task space (Dr = 3)."""

    source: str  # e.g. "skills", "learner"
    space: Literal["joint", "task"]
    times_s: NDArray  # (T,) relative to stamp_s
    positions: NDArray  # (T, Dr)
    stamp_s: float = 0.0
    skill_id: int = -1
    subject: str = ""
    plan_id: int = 0
    revision: int = 0  # re-conditioned versions of the same plan count up from 0
    skill: str = ""  # name of a learned task-space skill to execute instead of the samples


class LibraryRequest(_Msg, frozen=True, kw_only=True, tag="library_request@1"):
    pass


class LibrarySummary(_Msg, frozen=True, kw_only=True, tag="library_summary@1"):
    components: int
    demonstrations: int
    supports: tuple[float, ...] = ()  # (K,) s_k
    ages: tuple[int, ...] = ()  # (K,) v_k
    path: str = ""


# --- adaptation ----------------------------------------------------------------------------
class AdaptedTrajectory(_Msg, frozen=True, kw_only=True, tag="adapted_trajectory@1"):
    """The adapted task-space plan sent on to the sim, with how it was obtained."""

    stamp_s: float
    mode: AdaptationMode
    times_s: NDArray  # (T,) relative to stamp_s
    positions_m: NDArray  # (T, 3)
    phase: float = 0.0  # current phase z
    phase_velocity: float = 1.0  # dz/dt relative to nominal (eq. 3.4)
    min_predicted_distance_m: float = float("inf")
    solve_time_ms: float = 0.0
    feasible: bool = True
    fallback: str = ""  # "", "temporal", "stop"
    plan_id: int = 0
    prediction_stamp_s: float = 0.0  # stamp_s of the newest HumanPrediction used (0: none)
    min_separation_m: float = float("inf")  # body-to-body clearance robot / person now
    protective_distance_m: float = 0.0  # ISO/TS 15066 S_p now (0: not computed)
    safety: str = ""  # why the robot is slowed or stopped for safety ("" when it is not)


class PlanResult(_Msg, frozen=True, kw_only=True, tag="plan_result@1"):
    """How a plan sent to the adaptation service ended."""

    plan_id: int
    outcome: PlanOutcome
    stamp_s: float
    skill: str = ""
    reason: str = ""  # e.g. "unknown skill 'pick'", "perception lost", "replaced by plan 12"
    duration_s: float = 0.0  # from the first command to the end


class AdaptationModeRequest(_Msg, frozen=True, kw_only=True, tag="adaptation_mode_request@1"):
    """Query the adaptation service; with ``mode`` set, switch to it first (run time)."""

    mode: AdaptationMode | None = None


class AdaptationStatus(_Msg, frozen=True, kw_only=True, tag="adaptation_status@1"):
    """Reply of the adaptation queryable: the mode in force and counters."""

    mode: AdaptationMode
    plans_received: int = 0
    replans: int = 0
    infeasible_replans: int = 0
    active_plan_id: int = -1  # -1: no motion being executed
    phase: float = 0.0
    last_solve_time_ms: float = 0.0


# --- learner -------------------------------------------------------------------------------
class RLProposal(_Msg, frozen=True, kw_only=True, tag="rl_proposal@1"):
    """The robot's proposed next action before execution (thesis Alg. 2)."""

    episode: int
    step: int
    state: int
    state_description: dict[str, str]
    available_actions: tuple[int, ...]
    action_names: tuple[str, ...]
    proposed_action: int
    q_values: tuple[float, ...]
    advice_values: tuple[float, ...]
    confidence: float  # self-confidence beta
    reason: str
    deadline_s: float  # wall-clock time the advice window closes
    stamp_s: float = 0.0
    # "advice": a_pi awaits advice; "question": the robot doubts the teacher's suggestion
    # (Alg. 2 line 15) and waits for accept / refuse until deadline_s
    phase: Literal["advice", "question"] = "advice"
    question: str = ""  # "I am not sure if it is a good idea to do ... Is that okay?"
    suggested_action: int = -1  # the teacher's a_h being questioned
    robot_actions: tuple[int, ...] = ()  # argmax_a Q(s, a), offered instead
    task: str = ""  # "kitchen" | "sorting"


class TeacherInput(_Msg, frozen=True, kw_only=True, tag="teacher_input@1"):
    """What a person (or an oracle) tells the learner."""

    kind: TeacherInputKind
    episode: int
    step: int
    action: int = -1  # for suggest; for accept: which of the offered robot_actions (optional)
    feedback: int = 0  # +1, 0, -1 for feedback
    teacher: str = ""
    state: int = -1  # for modify_state: s_h of eq. 4.5, applied after the current step


class InputError(_Msg, frozen=True, kw_only=True, tag="input_error@1"):
    """Why a teacher input was not taken (Q and A unchanged)."""

    message: str
    stamp_s: float
    episode: int = -1
    step: int = -1


class RLDecision(_Msg, frozen=True, kw_only=True, tag="rl_decision@1"):
    """The action actually executed and who chose it (eq. 4.1)."""

    episode: int
    step: int
    state: int
    action: int
    action_name: str
    source: DecisionSource
    reason: str
    reward: float = 0.0
    next_state: int = -1
    stamp_s: float = 0.0
    robot_message: str = ""  # e.g. "I am not sure ... I think it is better to do ..."


class FeedbackWindow(_Msg, frozen=True, kw_only=True, tag="feedback_window@1"):
    episode: int
    step: int
    action: int
    open: bool
    deadline_s: float = 0.0
    action_name: str = ""
    feedback: int = 0  # when closing: the f_h taken (0 also when none came)


class EpisodeResult(_Msg, frozen=True, kw_only=True, tag="episode_result@1"):
    episode: int
    total_reward: float
    steps: int
    outcome: EpisodeOutcome
    confidence: float = 0.0
    stamp_s: float = 0.0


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

    ``message_type`` may be a single Struct or a union of tagged Structs.
    """
    decoder = _decoders.get(message_type)
    if decoder is None:
        decoder = _decoders[message_type] = msgspec.msgpack.Decoder(message_type)
    return decoder.decode(data)  # type: ignore[no-any-return]
