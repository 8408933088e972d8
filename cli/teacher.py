"""A simulated teacher at the console: answers the learner on the bus as a person would.

It reads what the console shows (``learner/proposal``, ``learner/feedback_window``) and
publishes :class:`~kobo.common.messages.TeacherInput` on ``learner/input``, the key the
console posts to. It knows what a person in the sorting study knows (thesis 4.3.2): the
task's structure (first go to the object, then pick it up), but not the hidden weight that
decides the box. So:

- advice: where the structure says what to do, it suggests that action; on the box choice
  it says "I don't know" (``dont_know``);
- the robot's question: it accepts the robot's first alternative;
- feedback: +1 / -1 on structure steps, 0 ("I don't know") on the box choice.

Each window is answered once (the learner re-announces open windows), after
``response_s``. This is demo glue, not an algorithm.
"""

from __future__ import annotations

import contextlib
import queue
import threading

import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.services.learner.tasks import make_task
from kobo.services.learner.tasks.base import NONE

__all__ = ["SimulatedTeacher"]

_log = structlog.get_logger(__name__)


class SimulatedTeacher:
    """Answers proposals, questions and feedback windows of one learner until stopped."""

    def __init__(self, bus: Bus, task: str = "sorting", response_s: float = 0.2) -> None:
        self._bus = bus
        self._task = make_task(task)
        self._response_s = response_s
        self._inbox: queue.Queue[m.RLProposal | m.FeedbackWindow] = queue.Queue(maxsize=1000)
        self._answered: set[tuple[str, int, int]] = set()
        self._states: dict[tuple[int, int], int] = {}  # (episode, step) -> state proposed in
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teacher", daemon=True)
        self.inputs = 0
        bus.subscribe(bus.keys.learner_proposal, self._put)
        bus.subscribe(bus.keys.learner_feedback_window, self._put)

    def _put(self, message: m.RLProposal | m.FeedbackWindow, _key: str) -> None:
        with contextlib.suppress(queue.Full):  # open windows are re-announced anyway
            self._inbox.put_nowait(message)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _send(self, kind: m.TeacherInputKind, episode: int, step: int, **fields: int) -> None:
        if self._stop.wait(self._response_s):
            return
        message = m.TeacherInput(
            kind=kind, episode=episode, step=step, teacher="simulated", **fields
        )
        self._bus.publish(self._bus.keys.learner_input, message)
        self.inputs += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                message = self._inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if isinstance(message, m.RLProposal):
                self._on_proposal(message)
            elif message.open:
                self._on_feedback(message)

    def _once(self, kind: str, episode: int, step: int) -> bool:
        key = (kind, episode, step)
        if key in self._answered:
            return False
        self._answered.add(key)
        if len(self._answered) > 10_000:  # a long demo: keep the recent ones
            self._answered = set(sorted(self._answered, key=lambda k: (k[1], k[2]))[-1000:])
        return True

    def _on_proposal(self, p: m.RLProposal) -> None:
        if not self._once(p.phase, p.episode, p.step):
            return
        self._states[(p.episode, p.step)] = p.state
        if p.phase == "question":
            action = p.robot_actions[0] if p.robot_actions else -1
            self._send("accept", p.episode, p.step, action=action)
            return
        known = int(self._task.structure_advice[p.state])
        if known != NONE and known in p.available_actions:
            self._send("suggest", p.episode, p.step, action=known)
        else:
            self._send("dont_know", p.episode, p.step)  # the box: nobody can know

    def _on_feedback(self, w: m.FeedbackWindow) -> None:
        if not self._once("feedback", w.episode, w.step):
            return
        state = self._states.pop((w.episode, w.step), None)
        known = NONE if state is None else int(self._task.structure_advice[state])
        value = 0 if known == NONE else (1 if known == w.action else -1)
        self._send("feedback", w.episode, w.step, feedback=value)
