"""What the simulated Panda does for each task action (pure: builds sim commands).

Every action of both tasks becomes one command on the sim command key:

- GO-TO-<place>            -> :class:`TaskTarget` to the place (IK, jerk-limited);
- GRASP-* / PICK-UP        -> :class:`TaskTrajectory` down 12 cm to the object and back up;
- PUT-DOWN / DROP          -> the same down-and-up motion (release at the bottom);
- POUR                     -> :class:`JointTrajectory` turning the wrist (joint 7) by 1.6 rad
                              and back, from the current joint configuration.

Places are metres in the robot base frame, inside the Panda's comfortable workspace.
"""

from __future__ import annotations

import numpy as np

from kobo.common import messages as m
from kobo.services.learner.tasks import kitchen, sorting

__all__ = ["PLACES_M", "motion_for", "place_of"]

PLACES_M: dict[str, tuple[float, float, float]] = {
    "home": (0.35, 0.0, 0.50),
    "shelf": (0.45, 0.35, 0.45),
    "bowl": (0.50, -0.25, 0.30),
    "object": (0.55, 0.0, 0.30),
    "box1": (0.35, 0.40, 0.30),
    "box2": (0.35, -0.40, 0.30),
}
DIP_M = 0.12  # how far grasp / put-down / drop go down
DIP_S = 1.5  # duration of each half of the dip
POUR_RAD = 1.6  # wrist turn of POUR
POUR_S = 1.5
WRIST_MAX_RAD = 2.8973  # joint 7 limit


def place_of(task: str, state: int) -> str:
    """Where the arm is in ``state`` (a key of :data:`PLACES_M`)."""
    if task == "kitchen":
        arm, _, _ = kitchen.decode(state)
        return ("bowl", "home", "shelf")[arm]
    if task == "sorting":
        position = state % len(sorting.POSITIONS)
        return ("home", "object", "box1", "box2")[position]
    raise ValueError(f"unknown task {task!r}")


def motion_for(
    task: str,
    action_name: str,
    state: int,
    joint_position_rad: tuple[float, ...] | None,
    command_id: int,
) -> m.JointTarget | m.JointTrajectory | m.TaskTarget | m.TaskTrajectory | None:
    """The sim command that performs ``action_name`` from ``state``; None if it needs a
    joint configuration (POUR) and none is known."""
    if action_name.startswith("GO-TO-"):
        place = action_name.removeprefix("GO-TO-").lower()
        return m.TaskTarget(position_m=PLACES_M[place], command_id=command_id)
    if action_name == "POUR":
        if joint_position_rad is None or len(joint_position_rad) != 7:
            return None
        q0 = np.asarray(joint_position_rad, dtype=np.float64)
        turn = POUR_RAD if q0[6] + POUR_RAD <= WRIST_MAX_RAD else -POUR_RAD
        tilted = q0.copy()
        tilted[6] += turn
        return m.JointTrajectory(
            times_s=m.NDArray.of([0.0, POUR_S, 2 * POUR_S]),
            positions_rad=m.NDArray.of(np.stack([q0, tilted, q0])),
            command_id=command_id,
        )
    # grasps, pick-up, put-down and drop: down to the object and back up
    top = np.asarray(PLACES_M[place_of(task, state)])
    bottom = top - np.asarray([0.0, 0.0, DIP_M])
    return m.TaskTrajectory(
        times_s=m.NDArray.of([0.0, DIP_S, 2 * DIP_S]),
        positions_m=m.NDArray.of(np.stack([top, bottom, top])),
        command_id=command_id,
    )
