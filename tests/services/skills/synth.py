"""Small synthetic coupled demonstrations for the skills tests (salad-like reaching skills).

Each skill moves the wrist from a rest point to a skill-specific goal along a skill-specific
bump; the robot's 7 joints follow a skill-specific smooth response whose end depends
linearly on where the hand ends (``COUPLING_RAD_PER_M``, the coupling Interaction ProMPs
learn). Subjects differ by an offset of the whole workspace and a speed factor; 1 cm
marker noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kobo.common.formats import Demonstration

GOALS_M = {
    "board": (0.45, -0.25, 0.05),
    "tomato": (0.5, 0.2, 0.1),
    "bowl": (0.2, 0.35, 0.0),
    "dressing": (0.3, 0.0, 0.45),
    "standup": (0.0, 0.0, 0.6),
}
BUMPS_M = {
    "board": (0.0, 0.0, 0.15),
    "tomato": (0.0, 0.1, 0.2),
    "bowl": (0.1, 0.0, 0.15),
    "dressing": (0.15, -0.1, 0.0),
    "standup": (-0.15, 0.0, 0.0),
}
REST_M = np.array([0.1, 0.0, 0.0])
# Robot response sensitivity to the hand's end point (rad per metre), one (7, 3) per skill.
COUPLING_RAD_PER_M = {
    label: np.random.default_rng(k).normal(0.0, 2.0, (7, 3))
    for k, label in enumerate(sorted(GOALS_M))
}


def robot_profile(label: str, z: np.ndarray) -> np.ndarray:
    k = sorted(GOALS_M).index(label)
    amp = 0.3 + 0.15 * np.arange(7)
    out: np.ndarray = np.stack(
        [amp[j] * np.sin(np.pi * z * (1 + (k + j) % 3) / 2) + 0.1 * k for j in range(7)], axis=1
    )
    return out


def robot_response(label: str, s: np.ndarray, goal_m: np.ndarray) -> np.ndarray:
    """The robot's response (T, 7) at progress ``s`` (T,) to a reach ending at ``goal_m``."""
    shift = COUPLING_RAD_PER_M[label] @ (np.asarray(goal_m) - np.asarray(GOALS_M[label]))
    out: np.ndarray = robot_profile(label, s) + np.outer(s, shift)
    return out


def make_demo(
    label: str,
    rng: np.random.Generator,
    *,
    subject: str = "s1",
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    duration_s: float | None = None,
    goal_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    rate_hz: float = 60.0,
    noise_m: float = 0.01,
    with_robot: bool = True,
    demo_id: str = "",
) -> Demonstration:
    dur = duration_s if duration_s is not None else float(rng.uniform(1.2, 1.8))
    t = np.arange(0.0, dur, 1.0 / rate_hz)
    z = t / t[-1]
    s = 0.5 - 0.5 * np.cos(np.pi * z)  # smooth start and stop
    goal = np.array(GOALS_M[label]) + np.asarray(goal_offset_m) + rng.normal(0, 0.04, 3)
    bump = np.array(BUMPS_M[label]) * rng.uniform(0.8, 1.2)
    path = REST_M + np.outer(s, goal - REST_M) + np.outer(np.sin(np.pi * s), bump)
    path = path + np.asarray(offset_m) + rng.normal(0, noise_m, path.shape)
    robot = (
        robot_response(label, s, goal) + rng.normal(0, 0.01, (t.size, 7)) if with_robot else None
    )
    return Demonstration(
        demo_id=demo_id or f"{subject}/{label}/{rng.integers(1 << 30)}",
        times_s=t,
        human=path,
        human_columns=("x", "y", "z"),
        robot=robot,
        robot_columns=tuple(f"q{i}" for i in range(1, 8)) if with_robot else (),
        subject=subject,
    )


def calibration(offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Half circles in x-y and y-z around the rest point, radius 0.7 m; shape (T, 3)."""
    a = np.linspace(0, np.pi, 100)
    xy = np.stack([0.7 * np.sin(a), 0.7 * np.cos(a), np.zeros_like(a)], axis=1)
    yz = np.stack([np.zeros_like(a), 0.7 * np.cos(a), 0.7 * np.sin(a) - 0.05], axis=1)
    out: np.ndarray = np.concatenate([xy, yz]) + REST_M + np.asarray(offset_m)
    return out


def write_csv(path: Path, demo: Demonstration) -> None:
    cols = ["t"] + [f"h_{c}" for c in demo.human_columns] + [f"r_{c}" for c in demo.robot_columns]
    data = [demo.times_s[:, None], demo.human]
    if demo.robot is not None:
        data.append(demo.robot)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.hstack(data), delimiter=",", header=",".join(cols), comments="", fmt="%.6f")
