"""Configuration of the learner service (``[learner]`` table, ``--set key=value``)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from kobo.common.config import Config

__all__ = ["LearnerConfig"]

Seconds = Annotated[float, msgspec.Meta(ge=0.0)]


class LearnerConfig(Config, frozen=True, kw_only=True):
    task: Literal["kitchen", "sorting"] = "kitchen"
    confidence: Literal["off", "heuristic", "state"] = "off"
    subgoals: bool = False  # the teacher's subgoal rewards of the task (eq. 4.3-4.6)
    # or the teacher's own (eq. 4.3-4.4): state variables -> values as the console shows
    # them, e.g. [{bowl = "SUGAR"}, {bowl = "LEMON-JUICE"}]; replaces the task's when given
    subgoal_rewards: tuple[dict[str, str], ...] = ()
    subgoal_eta: Annotated[float, msgspec.Meta(ge=0.0)] = 10.0  # eta of eq. 4.6 (thesis: 10)
    advice_window_s: Seconds = 10.0  # time to advise on a proposal (thesis: 10 s, Mode B 5 s)
    question_window_s: Seconds = 10.0  # time to answer the robot's question; then: refused
    feedback_window_s: Seconds = 10.0  # time for feedback after execution; 0: no window
    repeat_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0  # re-publish an open window this
    # often, so consoles that join (or a message lost while routes settle) catch up
    headless: bool = False  # True: do not move the simulated Panda (fast)
    # how actions move the robot: "sim" fixed motions straight to the sim; "skills" learned
    # task-space skills sent as plans to the adaptation service (adapted around the person)
    motion: Literal["sim", "skills"] = "sim"
    skill_library_path: str = ""  # the task's skills (kobo generate skills); motion="skills"
    plan_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 30.0  # wait for a skill's end
    motion_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 20.0  # wait for the sim
    state_path: str = "runs/learner/{task}.npz"  # Q and A tables; "" keeps them in memory
    seed: int = 0
    max_episodes: Annotated[int, msgspec.Meta(ge=0)] = 0  # stop after this many; 0: never
