"""The robot's sequential tasks in the shared workspace (thesis ch. 4) as places and skills.

Each action of the learner's tasks (:mod:`kobo.services.learner.tasks`) is executed as a
task-space skill: a ProMP (:class:`~kobo.common.promp.task.TaskProMP`) learned from
demonstrations. This module holds the places of both tasks, the naming of their skills and
a generator of kinesthetic-style demonstrations for every skill (what ``kobo generate
skills`` writes, and what ``kobo skills record`` lets a person teach instead).

Places (robot base frame, metres, hover height above the table; the layout of
:mod:`.pickplace`): in sorting the object is presented above the shared box E, where the
person reaches too, box 1 lies on the robot's side next to its supply F and box 2 on the
other side; the kitchen's shelf and bowl are where the person does not sit.

Skill names: ``"<from>-><to>"`` for a GO-TO from the place the arm is at, and
``"<verb>@<place>"`` for the actions done where the arm is (``pick``, ``drop``, ``grasp``,
``put-down``, ``pour``). :func:`skill_name` maps a task action to its skill.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from kobo.common.promp.task import TaskProMP
from kobo.scenarios.motion import min_jerk
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import RefillDemoConfig, refill_demonstrations

__all__ = [
    "PLACES_M",
    "TASKS",
    "learn_task_skills",
    "skill_demonstrations",
    "skill_name",
    "skill_names",
]

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

TASKS = ("sorting", "kitchen")
PLACES_M: dict[str, dict[str, Vec3]] = {
    "sorting": {
        "home": (0.35, 0.00, 0.45),
        "object": (0.50, 0.25, 0.20),  # above the shared box E
        "box1": (0.30, 0.50, 0.20),  # next to the robot's supply F
        "box2": (0.40, -0.40, 0.20),
    },
    "kitchen": {
        "home": (0.35, 0.00, 0.45),
        "shelf": (0.45, 0.35, 0.35),
        "bowl": (0.50, -0.25, 0.25),
    },
}
VERBS: dict[str, tuple[str, ...]] = {
    "sorting": ("pick", "drop"),
    "kitchen": ("grasp", "put-down", "pour"),
}
DIP_M = 0.10  # pick / drop / grasp / put-down go down this far and back up
POUR_RADIUS_M = 0.04  # pour: a small circle over the place
# GO-TO demonstrations: shorter than the refills, a lower via point, a few avoiding ones
GOTO_DEMOS = RefillDemoConfig(n_direct=5, n_avoid=3, duration_s=2.0, lift_m=0.08)
VERB_DURATION_S = 1.6


def _check(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")


def skill_names(task: str) -> tuple[str, ...]:
    """Every skill of ``task``: the GO-TOs between its places and its verbs at each place."""
    _check(task)
    places = tuple(PLACES_M[task])
    gotos = [f"{a}->{b}" for a in places for b in places if a != b]
    return (*gotos, *(f"{v}@{p}" for v in VERBS[task] for p in places))


def skill_name(task: str, action_name: str, place: str) -> str:
    """The skill executing ``action_name`` (e.g. ``GO-TO-BOX1``) with the arm at ``place``."""
    _check(task)
    if action_name.startswith("GO-TO-"):
        return f"{place}->{action_name.removeprefix('GO-TO-').lower()}"
    verb = {"PICK-UP": "pick", "DROP": "drop", "PUT-DOWN": "put-down", "POUR": "pour"}.get(
        action_name, "grasp" if action_name.startswith("GRASP-") else ""
    )
    if not verb:
        raise ValueError(f"{task} has no action {action_name!r}")
    return f"{verb}@{place}"


def _verb_demo(
    verb: str, place: FloatArray, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    duration = VERB_DURATION_S * float(np.exp(0.08 * rng.standard_normal()))
    times = np.linspace(0.0, duration, max(round(duration * 100) + 1, 3))
    s = min_jerk(times / duration)
    top = place + 0.01 * rng.standard_normal(3) * np.array([1.0, 1.0, 0.3])
    path = np.repeat(top[None, :], times.size, axis=0)
    if verb == "pour":
        angle = 2.0 * np.pi * s
        radius = POUR_RADIUS_M * (1.0 + 0.1 * rng.standard_normal())
        path[:, 0] += radius * np.sin(angle)
        path[:, 1] += radius * (1.0 - np.cos(angle))
    else:  # down to the object and back up
        dip = DIP_M * (1.0 + 0.05 * rng.standard_normal())
        path[:, 2] -= dip * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
    return times, path


def skill_demonstrations(
    task: str, rng: np.random.Generator, per_skill: int = 8
) -> dict[str, list[tuple[FloatArray, FloatArray]]]:
    """``per_skill`` demonstrations ``(times (T,), positions (T, 3))`` of every skill."""
    _check(task)
    if per_skill < 2:
        raise ValueError(f"per_skill must be at least 2, got {per_skill}")
    places = {name: np.asarray(p, dtype=np.float64) for name, p in PLACES_M[task].items()}
    person = LAYOUT.position("A")
    out: dict[str, list[tuple[FloatArray, FloatArray]]] = {}
    n_avoid = min(GOTO_DEMOS.n_avoid, per_skill // 3)
    goto = RefillDemoConfig(
        n_direct=per_skill - n_avoid,
        n_avoid=n_avoid,
        duration_s=GOTO_DEMOS.duration_s,
        lift_m=GOTO_DEMOS.lift_m,
    )
    for name in skill_names(task):
        if "->" in name:
            a, b = name.split("->")
            out[name] = refill_demonstrations(places[a], places[b], person, rng, goto)
        else:
            verb, place = name.split("@")
            out[name] = [_verb_demo(verb, places[place], rng) for _ in range(per_skill)]
    return out


def learn_task_skills(
    task: str, rng: np.random.Generator, per_skill: int = 8, names: Sequence[str] = ()
) -> list[TaskProMP]:
    """The task-space ProMPs of ``task``'s skills (all, or ``names``), learned from
    :func:`skill_demonstrations`."""
    demos = skill_demonstrations(task, rng, per_skill)
    chosen = names or tuple(demos)
    unknown = sorted(set(chosen) - set(demos))
    if unknown:
        raise ValueError(f"{task} has no skill {', '.join(map(repr, unknown))}")
    return [TaskProMP.fit(name, demos[name]) for name in chosen]
