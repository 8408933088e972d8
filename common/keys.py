"""Every Zenoh key expression Kobo uses, built in one place.

Services never write key strings themselves; they ask a :class:`Keys` for the cell they run
in. Layout (``<cell>`` defaults to ``lab``, ``<subject>`` names a tracked person)::

    kobo/<cell>/mocap/<subject>/wrist          WristPose            150 Hz per subject
    kobo/<cell>/sim/joint_state                JointState           >= 100 Hz
    kobo/<cell>/sim/command                    SimCommand           on change / streamed
    kobo/<cell>/sim/executed                   ExecutedCommand      per accepted command
    kobo/<cell>/sim/status                     queryable: SimStatusRequest -> SimStatus
    kobo/<cell>/sim/events                     TaskEvent            sporadic
    kobo/<cell>/perception/<subject>/goals     GoalModel            on change
    kobo/<cell>/perception/<subject>/belief    GoalBelief           every frame
    kobo/<cell>/perception/<subject>/prediction HumanPrediction     configurable rate
    kobo/<cell>/skills/demonstrations          Demonstration        sporadic (FIFO)
    kobo/<cell>/skills/<subject>/activation    SkillActivation      while a motion unfolds
    kobo/<cell>/skills/robot_trajectory        RobotTrajectory      per recognised motion
    kobo/<cell>/skills/library                 queryable: LibraryRequest -> LibrarySummary
    kobo/<cell>/adaptation/plan                RobotTrajectory      per skill call / refill plan
    kobo/<cell>/adaptation/trajectory          AdaptedTrajectory    replanning rate
    kobo/<cell>/adaptation/mode                queryable: AdaptationModeRequest -> AdaptationStatus
    kobo/<cell>/learner/proposal               RLProposal           per step
    kobo/<cell>/learner/decision               RLDecision           per step
    kobo/<cell>/learner/feedback_window        FeedbackWindow       per step
    kobo/<cell>/learner/episode                EpisodeResult        per episode
    kobo/<cell>/learner/input                  TeacherInput         sporadic (FIFO)
    kobo/<cell>/learner/input_error            InputError           per rejected input
    kobo/<cell>/@alive/<service>               liveliness token     while the service is up

``@alive`` is a verbatim chunk: ``kobo/<cell>/**`` data subscribers never match it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ROOT", "Keys", "subject_of"]

ROOT = "kobo"


def _check_chunk(name: str, value: str) -> str:
    if not value or any(c in value for c in "/*$?#@ "):
        raise ValueError(f"{name} {value!r} must be a non-empty key chunk without / * $ ? # @")
    return value


@dataclass(frozen=True, slots=True)
class Keys:
    """Key expressions for one cell (one robot and the people next to it)."""

    cell: str = "lab"

    def __post_init__(self) -> None:
        _check_chunk("cell", self.cell)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.cell}"

    @property
    def everything(self) -> str:
        """All data of the cell (liveliness tokens excluded by the verbatim ``@alive``)."""
        return f"{self.prefix}/**"

    # --- mocap -------------------------------------------------------------------------
    def wrist(self, subject: str) -> str:
        return f"{self.prefix}/mocap/{_check_chunk('subject', subject)}/wrist"

    @property
    def wrist_any(self) -> str:
        return f"{self.prefix}/mocap/*/wrist"

    # --- sim ---------------------------------------------------------------------------
    @property
    def sim_joint_state(self) -> str:
        return f"{self.prefix}/sim/joint_state"

    @property
    def sim_command(self) -> str:
        return f"{self.prefix}/sim/command"

    @property
    def sim_executed(self) -> str:
        return f"{self.prefix}/sim/executed"

    @property
    def sim_status(self) -> str:
        return f"{self.prefix}/sim/status"

    @property
    def sim_events(self) -> str:
        return f"{self.prefix}/sim/events"

    # --- perception --------------------------------------------------------------------
    def goals(self, subject: str) -> str:
        return f"{self.prefix}/perception/{_check_chunk('subject', subject)}/goals"

    def belief(self, subject: str) -> str:
        return f"{self.prefix}/perception/{_check_chunk('subject', subject)}/belief"

    def prediction(self, subject: str) -> str:
        return f"{self.prefix}/perception/{_check_chunk('subject', subject)}/prediction"

    @property
    def prediction_any(self) -> str:
        return f"{self.prefix}/perception/*/prediction"

    # --- skills ------------------------------------------------------------------------
    @property
    def demonstrations(self) -> str:
        return f"{self.prefix}/skills/demonstrations"

    def activation(self, subject: str) -> str:
        return f"{self.prefix}/skills/{_check_chunk('subject', subject)}/activation"

    @property
    def activation_any(self) -> str:
        return f"{self.prefix}/skills/*/activation"

    @property
    def robot_trajectory(self) -> str:
        return f"{self.prefix}/skills/robot_trajectory"

    @property
    def skills_library(self) -> str:
        return f"{self.prefix}/skills/library"

    # --- adaptation --------------------------------------------------------------------
    @property
    def adaptation_plan(self) -> str:
        return f"{self.prefix}/adaptation/plan"

    @property
    def adapted_trajectory(self) -> str:
        return f"{self.prefix}/adaptation/trajectory"

    @property
    def adaptation_mode(self) -> str:
        return f"{self.prefix}/adaptation/mode"

    # --- learner -----------------------------------------------------------------------
    @property
    def learner_proposal(self) -> str:
        return f"{self.prefix}/learner/proposal"

    @property
    def learner_decision(self) -> str:
        return f"{self.prefix}/learner/decision"

    @property
    def learner_feedback_window(self) -> str:
        return f"{self.prefix}/learner/feedback_window"

    @property
    def learner_episode(self) -> str:
        return f"{self.prefix}/learner/episode"

    @property
    def learner_input(self) -> str:
        return f"{self.prefix}/learner/input"

    @property
    def learner_input_error(self) -> str:
        return f"{self.prefix}/learner/input_error"

    # --- health ------------------------------------------------------------------------
    def alive(self, service: str) -> str:
        return f"{self.prefix}/@alive/{_check_chunk('service', service)}"

    @property
    def alive_any(self) -> str:
        return f"{self.prefix}/@alive/*"


def subject_of(key: str) -> str:
    """The ``<subject>`` chunk of a per-subject key (``kobo/<cell>/<area>/<subject>/...``)."""
    parts = key.split("/")
    if len(parts) < 5 or parts[0] != ROOT:
        raise ValueError(f"{key!r} is not a per-subject Kobo key")
    return parts[3]
