"""The learner service: runs MINT-RL episodes live with a teacher on the bus.

Wiring only: decode teacher input, drive :class:`~.session.LiveLearner` through Alg. 2,
publish what happens, move the simulated Panda, persist the tables.

Keys (see :mod:`kobo.common.keys`):

- publishes ``learner/proposal`` (RLProposal: state, a_pi, Q, A, beta, why, deadline; and the
  robot's questions), ``learner/decision`` (RLDecision), ``learner/feedback_window``,
  ``learner/episode`` (EpisodeResult), ``learner/input_error`` (InputError), and one motion
  per executed action unless ``headless``: with ``motion="sim"`` a fixed command on
  ``sim/command`` (after taking control), with ``motion="skills"`` a learned task-space
  skill as a plan on ``adaptation/plan`` (``RobotTrajectory`` naming the skill), waiting
  for its ``PlanResult`` (``adaptation/plan_result``) before the next step; an action
  without a learned skill is answered with an InputError and not executed;
- consumes ``learner/input`` (TeacherInput, FIFO; malformed payloads are answered with an
  InputError and counted in ``bus.stats.malformed``) and ``sim/joint_state`` (newest wins).

Windows: advice ``advice_window_s`` (no input: a_pi is executed), question
``question_window_s`` (no answer: the teacher's suggestion stands), feedback
``feedback_window_s`` (no feedback: f_h = 0). Input whose episode/step do not match the open
window, whose kind belongs to another window, or that names a bad action is answered with an
InputError and changes nothing.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus, BusError
from kobo.common.control import SimControl
from kobo.services.learner.actions import MissingSkillError, load_skills, skill_plan
from kobo.services.learner.choices import params_for
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.mintrl import Confidence, MintConfig
from kobo.services.learner.motions import motion_for
from kobo.services.learner.session import BadInputError, Ended, LiveLearner, Phase, Proposal
from kobo.services.learner.store import resume_learner, save_learner
from kobo.services.learner.subgoals import subgoal_masks
from kobo.services.learner.tasks import make_task

__all__ = ["LearnerService"]

_log = structlog.get_logger(__name__)
_POLL_S = 0.05  # granularity at which a waiting window notices ``stop``
_PLAN_ID_BASE = 5_000_000  # the learner's plan ids (other planners count from 1 and 1000)
_STATUS_POLL_S = 0.2  # how often a skill's progress is read from the adaptation status


class LearnerService:
    name = "learner"

    def __init__(self, config: LearnerConfig) -> None:
        self.config = config
        self.task = make_task(config.task)
        self.params = params_for(config.task)
        self.mint_config = MintConfig(
            gamma=self.params.gamma,
            confidence=Confidence(config.confidence),
            delta_beta=self.params.delta_beta,
            i_min=self.params.i_min,
        )
        self.path = Path(config.state_path.format(task=config.task)) if config.state_path else None
        learner = resume_learner(self.path, config.task, self.mint_config) if self.path else None
        self.live = LiveLearner(
            self.task,
            self.params,
            self.mint_config,
            subgoals=config.subgoals,
            seed=config.seed,
            learner=learner,
            subgoal_masks=(
                subgoal_masks(self.task, config.subgoal_rewards) if config.subgoal_rewards else None
            ),
            eta=config.subgoal_eta,
        )
        self.inputs: queue.Queue[m.TeacherInput] = queue.Queue(maxsize=1000)
        self.errors = 0
        # the most recent inputs taken, in order (for tools and tests); bounded so a
        # long-running learner does not grow without limit
        self.accepted: collections.deque[m.TeacherInput] = collections.deque(maxlen=1000)
        self.episodes_done = 0
        self._lock = threading.Lock()  # guards the open window seen by the input callback
        self._window: tuple[int, int] | None = None
        self._pending_state = -1
        self._command_id = 0
        self._closed_feedback: tuple[int, int] | None = None  # the last feedback window
        # motion="skills": every action is a learned task-space skill, adapted around people
        self.skills = (
            load_skills(config.skill_library_path)
            if config.motion == "skills" and not config.headless
            else {}
        )
        if config.motion == "skills" and not config.headless and not config.skill_library_path:
            raise ValueError("motion = 'skills' needs skill_library_path (kobo generate skills)")
        self._plan_id = _PLAN_ID_BASE
        self.skill_executions = 0  # plans sent
        self.skill_outcomes: collections.Counter[str] = collections.Counter()  # done, failed..
        self.skills_missing = 0

    # --- service protocol ----------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self.bus = bus
        self.joint_state = bus.latest(bus.keys.sim_joint_state)
        self.control = SimControl(bus)
        self.plan_results = bus.queue(bus.keys.plan_result, maxsize=1000)
        bus.subscribe(
            bus.keys.learner_input,
            self._on_input,
            on_malformed=lambda _key, exc: self._error(f"malformed teacher input: {exc}"),
        )
        if self.path is not None:
            _log.info("learner.state", path=str(self.path), episodes=self.live.episode)

    def run(self, stop: threading.Event) -> None:
        limit = self.config.max_episodes
        while not stop.is_set() and (limit == 0 or self.episodes_done < limit):
            self._step(stop)

    def close(self) -> None:
        self._persist()

    # --- input ---------------------------------------------------------------------------
    def _on_input(self, message: m.TeacherInput, key: str) -> None:
        try:
            self.inputs.put_nowait(message)
        except queue.Full:
            self.bus.stats.dropped[key] += 1
            self._error("teacher input dropped: the learner is not keeping up", message)

    def _error(self, text: str, message: m.TeacherInput | None = None) -> None:
        self.errors += 1
        _log.warning("learner.input_error", error=text)
        self.bus.publish(
            self.bus.keys.learner_input_error,
            m.InputError(
                message=text,
                stamp_s=time.time(),
                episode=message.episode if message else -1,
                step=message.step if message else -1,
            ),
        )

    def _wait(
        self,
        kinds: tuple[str, ...],
        deadline_s: float,
        stop: threading.Event,
        announce: Callable[[], None] | None = None,
    ) -> m.TeacherInput | None:
        """The first valid input of ``kinds`` for the open window before the deadline.

        ``announce()`` publishes now and every ``repeat_s`` while waiting.
        """
        window = (self.live.episode, self.live.step)
        next_announce = 0.0
        while not stop.is_set():
            now = time.time()
            remaining = deadline_s - now
            if remaining <= 0:
                return None
            if announce is not None and now >= next_announce:
                announce()
                next_announce = now + self.config.repeat_s
            try:
                message = self.inputs.get(timeout=min(remaining, _POLL_S))
            except queue.Empty:
                continue
            late_neutral = (
                message.kind == "feedback"
                and message.feedback == 0
                and (message.episode, message.step) == self._closed_feedback
            )
            if late_neutral:
                # "no feedback" for the window that just closed: f_h = 0 was taken anyway
                # (e.g. an automatic answer that crossed the deadline); nothing to tell.
                _log.debug("learner.late_neutral_feedback", episode=message.episode)
            elif (message.episode, message.step) != window:
                self._error(
                    f"{message.kind} for episode {message.episode} step {message.step} is "
                    f"outside the open window (episode {window[0]} step {window[1]})",
                    message,
                )
            elif message.kind == "modify_state":
                if 0 <= message.state < self.task.state_count:
                    self._pending_state = message.state
                else:
                    self._error(
                        f"state {message.state} is outside 0..{self.task.state_count - 1}", message
                    )
            elif message.kind not in kinds:
                self._error(
                    f"{message.kind} is not taken now (the {self.live.phase} window is open)",
                    message,
                )
            elif message.kind == "suggest" or (message.kind == "accept" and message.action >= 0):
                try:
                    if message.kind == "suggest":
                        self.live.check_action(message.action)
                    self.accepted.append(message)
                    return message
                except BadInputError as exc:
                    self._error(str(exc), message)
            elif message.kind == "feedback" and message.feedback not in (-1, 0, 1):
                self._error(f"feedback {message.feedback} must be +1, 0 or -1", message)
            else:
                self.accepted.append(message)
                return message
        return None

    # --- one step of Alg. 2 ----------------------------------------------------------------
    def _step(self, stop: threading.Event) -> None:
        live, cfg, keys = self.live, self.config, self.bus.keys
        proposal = live.propose()
        deadline = time.time() + cfg.advice_window_s
        offer = self._proposal(proposal, deadline)
        advice = self._wait(
            ("suggest", "reject", "dont_know"),
            deadline,
            stop,
            lambda: self.bus.publish(keys.learner_proposal, offer),
        )
        if stop.is_set():
            return
        kind = advice.kind if advice is not None else "none"
        try:
            question = live.advise(kind, advice.action if advice is not None else -1)
        except BadInputError as exc:  # validated in _wait; kept as a guard
            self._error(str(exc), advice)
            question = live.advise("none")
        if question is not None:
            deadline = time.time() + cfg.question_window_s
            asked = msgspec.structs.replace(
                self._proposal(proposal, deadline),
                phase="question",
                question=question.message,
                suggested_action=question.suggested,
                robot_actions=question.robot_actions,
            )
            reply = self._wait(
                ("accept", "refuse"),
                deadline,
                stop,
                lambda: self.bus.publish(keys.learner_proposal, asked),
            )
            accept = reply is not None and reply.kind == "accept"
            try:
                live.answer(accept, reply.action if reply is not None and accept else -1)
            except BadInputError as exc:
                self._error(str(exc), reply)
                live.answer(False)
        decision = live.execute()
        names = self.task.action_names
        self.bus.publish(
            keys.learner_decision,
            m.RLDecision(
                episode=decision.episode,
                step=decision.step,
                state=decision.state,
                action=decision.action,
                action_name=names[decision.action] if decision.action >= 0 else "(rejected)",
                source=decision.source,
                reason=decision.reason,
                reward=decision.reward,
                next_state=decision.next_state,
                stamp_s=time.time(),
                robot_message=decision.robot_message,
            ),
        )
        feedback = 0
        if decision.action >= 0:
            if not cfg.headless and cfg.motion == "skills":
                self._execute_skill(names[decision.action], decision.state, stop)
            elif not cfg.headless:
                self._move(names[decision.action], decision.state, stop)
            if cfg.feedback_window_s > 0:
                feedback = self._feedback(decision.action, stop)
        if stop.is_set():
            return
        ended = live.learn(feedback, self._pending_state)
        self._pending_state = -1
        if ended is not None:
            self._episode(ended)
        self._persist()

    def _feedback(self, action: int, stop: threading.Event) -> int:
        live, keys = self.live, self.bus.keys
        deadline = time.time() + self.config.feedback_window_s
        window = m.FeedbackWindow(
            episode=live.episode,
            step=live.step,
            action=action,
            open=True,
            deadline_s=deadline,
            action_name=self.task.action_names[action],
        )
        message = self._wait(
            ("feedback",),
            deadline,
            stop,
            lambda: self.bus.publish(keys.learner_feedback_window, window),
        )
        feedback = message.feedback if message is not None else 0
        self._closed_feedback = (window.episode, window.step)
        closed = msgspec.structs.replace(window, open=False, feedback=feedback)
        self.bus.publish(keys.learner_feedback_window, closed)
        return feedback

    def _episode(self, ended: Ended) -> None:
        self.episodes_done += 1
        result = m.EpisodeResult(
            episode=ended.episode,
            total_reward=ended.total_reward,
            steps=ended.steps,
            outcome=ended.outcome,
            confidence=ended.confidence,
            stamp_s=time.time(),
        )
        self.bus.publish(self.bus.keys.learner_episode, result)
        _log.info("learner.episode", episode=ended.episode, outcome=ended.outcome)

    def _move(self, action_name: str, state: int, stop: threading.Event) -> None:
        """Send the action's motion and wait until the sim holds it (or time out)."""
        self._command_id += 1
        joints = self.joint_state.get()
        command = motion_for(
            self.config.task,
            action_name,
            state,
            tuple(joints.position_rad) if joints is not None else None,
            self._command_id,
        )
        if command is None:
            _log.warning("learner.no_motion", action=action_name, reason="no joint state yet")
            return
        self.control.take()
        self.bus.publish(self.bus.keys.sim_command, command)
        deadline = time.monotonic() + self.config.motion_timeout_s
        while not stop.is_set() and time.monotonic() < deadline:
            state_msg = self.joint_state.wait(_POLL_S)
            if (
                state_msg is not None
                and state_msg.command_id == self._command_id
                and state_msg.mode == "idle"
            ):
                return
        if not stop.is_set():
            _log.warning("learner.motion_timeout", action=action_name, id=self._command_id)

    def _execute_skill(self, action_name: str, state: int, stop: threading.Event) -> None:
        """Send the action's skill to the adaptation service; wait for the motion's end."""
        self._plan_id += 1
        plan_id = self._plan_id
        try:
            plan = skill_plan(
                self.config.task, action_name, state, self.skills, plan_id, time.time()
            )
        except MissingSkillError as exc:
            self.skills_missing += 1
            self._error(f"{action_name} not executed: {exc}")
            return
        keys = self.bus.keys
        self.bus.publish(keys.adaptation_plan, plan)
        self.skill_executions += 1
        outcome = self._plan_outcome(plan_id, stop)
        self.skill_outcomes[outcome] += 1
        log = _log.info if outcome == "done" else _log.warning
        log("learner.skill", action=action_name, skill=plan.skill, plan=plan_id, outcome=outcome)

    def _plan_outcome(self, plan_id: int, stop: threading.Event) -> str:
        """How plan ``plan_id`` ended: its PlanResult, or -- from an adaptation service that
        does not send one -- its end seen in the adaptation status ("done"), or "timeout"."""
        deadline = time.monotonic() + self.config.plan_timeout_s
        started = False
        next_poll = 0.0
        while not stop.is_set() and time.monotonic() < deadline:
            item = self.plan_results.get(_POLL_S)
            if item is not None and item[0].plan_id == plan_id:
                return item[0].outcome
            now = time.monotonic()
            if now < next_poll:
                continue
            next_poll = now + _STATUS_POLL_S
            try:
                status = self.bus.query(
                    self.bus.keys.adaptation_mode, m.AdaptationModeRequest(), timeout_s=1.0
                )
            except BusError:
                continue
            if status.active_plan_id == plan_id:
                started = True
            elif started:
                return "done"
        return "stopped" if stop.is_set() else "timeout"

    def _proposal(self, p: Proposal, deadline_s: float) -> m.RLProposal:
        names = self.task.action_names
        return m.RLProposal(
            episode=p.episode,
            step=p.step,
            state=p.state,
            state_description=self.live.describe(),
            available_actions=p.available,
            action_names=names,
            proposed_action=p.action,
            q_values=p.q_values,
            advice_values=p.advice_values,
            confidence=p.confidence,
            reason=p.reason,
            deadline_s=deadline_s,
            stamp_s=time.time(),
            task=self.config.task,
        )

    def _persist(self) -> None:
        if self.path is not None and self.live.phase is Phase.IDLE:
            save_learner(self.path, self.live.learner, self.config.task)
