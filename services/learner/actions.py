"""The learner's task actions as learned task-space skills (pure: builds plans, no bus).

Each action of the learner's task is one skill of :mod:`kobo.scenarios.robot_tasks`, named
by the action and the place the arm is at (``object->box1``, ``pick@object``). The plan
sent to the adaptation service names the skill (``RobotTrajectory.skill``; the service
executes it from its library, adapted around the predicted person) and carries the skill's
mean path sampled at ``samples`` phases (``times_s: (T,)`` from 0 to the mean duration,
``positions: (T, 3)``), the nominal motion for a consumer that does not know the name.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from kobo.common import messages as m
from kobo.common.errors import KoboError
from kobo.common.promp.task import TaskProMP, load_promps
from kobo.scenarios.robot_tasks import skill_name
from kobo.services.learner.motions import place_of

__all__ = ["MissingSkillError", "load_skills", "skill_for", "skill_plan"]


class MissingSkillError(KoboError, LookupError):
    """No learned skill executes this action here."""


def load_skills(path: Path | str) -> dict[str, TaskProMP]:
    """The skill library at ``path``; ValueError naming the file when it cannot be read."""
    try:
        return load_promps(path)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the skill library ({exc.strerror or exc})") from exc
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a skill library ({exc})") from exc


def skill_for(task: str, action_name: str, state: int) -> str:
    """The name of the skill that performs ``action_name`` in ``state``."""
    return skill_name(task, action_name, place_of(task, state))


def skill_plan(
    task: str,
    action_name: str,
    state: int,
    library: Mapping[str, TaskProMP],
    plan_id: int,
    stamp_s: float,
    samples: int = 50,
) -> m.RobotTrajectory:
    """The plan executing ``action_name`` from ``state``; MissingSkillError when the library
    has no such skill."""
    name = skill_for(task, action_name, state)
    promp = library.get(name)
    if promp is None:
        raise MissingSkillError(
            f"no learned skill {name!r} for {action_name} (the library has "
            f"{len(library)} skills): teach it, e.g. with kobo generate skills or "
            f"kobo skills record"
        )
    phases = np.linspace(0.0, 1.0, samples)
    return m.RobotTrajectory(
        source="learner",
        space="task",
        times_s=m.NDArray.of(phases * promp.duration_s),
        positions=m.NDArray.of(promp.positions(phases)),
        stamp_s=stamp_s,
        plan_id=plan_id,
        skill=name,
    )
