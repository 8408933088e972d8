"""Sim real-time factor: ruckig + IK task-trajectory following vs physics-only, one run.

Each row advances the Panda by the same sim time with 1 kHz physics and reports the
wall time per physics step, the real-time factor the loop could sustain unpaced
(sim s / wall s), and the 99th percentile of one 5-step tick (one 200 Hz publish period
of ``kobo sim``), which must stay well below 5 ms for real time.

Rows: raw ``mj_step`` with zero torque (baseline); PandaSim holding still (ruckig + PD);
following a joint trajectory; following a task trajectory (a 10 cm circle at 0.5 Hz,
0.31 m/s) through DLS IK, position only and position + orientation. The note gives the
largest end-effector distance from the commanded path after the first 0.5 s (untimed).
A last row drives the arm with hostile commands (a TaskTarget into the table, ±100 rad
joint targets): contacts and joint limits make the law solve the constraints up to three
times a step; the note gives the worst measured |q̇| / Franka's limit (target <= 1).

Targets: every row sustains real time (RTF >= 1, unpaced, one core), the p99 tick stays
below the 5 ms publish period, the circle is followed within 2 mm, and no measured joint
velocity or position exceeds Franka's limits.

    .venv/bin/python benchmarks/sim_rtf.py [--quick] [--seconds S]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import mujoco
import numpy as np
from threadpoolctl import threadpool_limits

from kobo.bench.report import Report
from kobo.common import messages as m
from kobo.common.panda.limits import HOME_RAD
from kobo.common.panda.model import load_model
from kobo.services.sim.config import SimConfig
from kobo.services.sim.robot import PandaSim

TICK_STEPS = 5  # physics steps per 200 Hz tick


def _measure(
    step_tick: Callable[[], None],
    seconds: float,
    dt_s: float,
    after_tick: Callable[[], None] | None = None,
) -> tuple[float, float]:
    """Total wall time of the ticks and their 99th percentile (``after_tick`` not timed)."""
    ticks = round(seconds / (dt_s * TICK_STEPS))
    durations = np.empty(ticks)
    for k in range(ticks):
        t0 = time.perf_counter()
        step_tick()
        durations[k] = time.perf_counter() - t0
        if after_tick is not None:
            after_tick()
    return float(durations.sum()), float(np.percentile(durations, 99))


def baseline(seconds: float) -> tuple[float, float]:
    model = load_model()
    data = mujoco.MjData(model)
    data.qpos[:] = HOME_RAD
    mujoco.mj_forward(model, data)

    def tick() -> None:
        for _ in range(TICK_STEPS):
            mujoco.mj_step(model, data)

    return _measure(tick, seconds, model.opt.timestep)


def sim_row(seconds: float, command: m.SimCommand | None) -> tuple[float, float, PandaSim, float]:
    """Wall time, p99 tick, the sim, and the max end-effector tracking error [m] of a
    task trajectory after 0.5 s (NaN for other commands)."""
    sim = PandaSim(SimConfig())
    errors: list[float] = []
    path = None
    if isinstance(command, m.TaskTrajectory):
        times = command.times_s.to_numpy()
        points = command.positions_m.to_numpy()
        path = (times, points)
    if command is not None:
        sim.command(command)

    def record() -> None:
        if path is not None and sim.sim_time_s >= 0.5:
            expected = [np.interp(sim.sim_time_s, path[0], path[1][:, i]) for i in range(3)]
            errors.append(float(np.linalg.norm(sim.ee_position() - expected)))

    wall, p99 = _measure(lambda: sim.step(TICK_STEPS), seconds, sim.dt_s, record)
    return wall, p99, sim, max(errors) if errors else float("nan")


def hostile_row(seconds: float) -> tuple[float, float, PandaSim]:
    """The commands that broke the limits before issue 11, in turn, for ``seconds``."""
    sim = PandaSim(SimConfig())
    commands: list[m.SimCommand] = [
        m.TaskTarget(position_m=(0.0, 0.0, -3.0)),
        m.JointTarget(position_rad=(100.0,) * 7),
        m.JointTarget(position_rad=(-100.0,) * 7),
    ]
    ticks = [0]

    def next_command() -> None:
        if ticks[0] % max(1, round(seconds / sim.dt_s / TICK_STEPS / 3)) == 0 and commands:
            sim.command(commands.pop(0))
        ticks[0] += 1

    wall, p99 = _measure(lambda: sim.step(TICK_STEPS), seconds, sim.dt_s, next_command)
    return wall, p99, sim


def _task_trajectory(seconds: float, with_orientation: bool) -> m.TaskTrajectory:
    sim = PandaSim()
    pose = sim.ee_pose()
    t = np.linspace(0.0, seconds, max(2, int(seconds * 50)))
    # a horizontal circle of 10 cm radius at 0.5 Hz, starting at the home TCP position
    phase = 2 * np.pi * 0.5 * t
    p = pose.position_m + np.stack(
        [0.1 * (np.cos(phase) - 1.0), 0.1 * np.sin(phase), 0.0 * t], axis=1
    )
    quats = np.tile(pose.orientation_wxyz, (t.size, 1)) if with_orientation else None
    return m.TaskTrajectory(
        times_s=m.NDArray.of(t),
        positions_m=m.NDArray.of(p),
        orientations_wxyz=None if quats is None else m.NDArray.of(quats),
    )


def _joint_trajectory(seconds: float) -> m.JointTrajectory:
    t = np.linspace(0.0, seconds, max(2, int(seconds * 50)))
    q = np.array(HOME_RAD) + 0.4 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(7)
    return m.JointTrajectory(times_s=m.NDArray.of(t), positions_rad=m.NDArray.of(q))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 s of sim time per row")
    parser.add_argument("--seconds", type=float, default=10.0, help="sim time per row")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("sim_rtf", json_output=args.json)
    seconds = 2.0 if args.quick else args.seconds
    dt_s = SimConfig().physics_dt_s
    rows: list[tuple[str, float, float, str]] = []
    with threadpool_limits(1):
        wall, p99 = baseline(seconds)
        rows.append(("physics only (mj_step, zero torque)", wall, p99, ""))
        wall, p99, _, _ = sim_row(seconds, None)
        rows.append(("PandaSim hold (ruckig + PD)", wall, p99, ""))
        wall, p99, _, _ = sim_row(seconds, _joint_trajectory(seconds))
        rows.append(("joint trajectory (ruckig + PD)", wall, p99, ""))
        for label, orient in (
            ("task traj. position (+ DLS IK)", False),
            ("task traj. pose (+ 6-D IK)", True),
        ):
            wall, p99, sim, error_m = sim_row(seconds, _task_trajectory(seconds, orient))
            note = f"EE error {error_m * 1e3:.2f} mm, IK misses {sim.counters.ik_failures}"
            rows.append((label, wall, p99, note))
            if not orient:
                report.figure("task_circle_error_mm", error_m * 1e3)
        wall, p99, hostile = hostile_row(seconds)
        c = hostile.counters
        note = (
            f"max |qd|/limit {c.max_velocity_ratio:.3f}, violations v {c.velocity_violations} "
            f"q {c.position_violations}, reflex holds {c.reflex_stops}"
        )
        rows.append(("hostile: table + +-100 rad (limits)", wall, p99, note))
    base_wall = rows[0][1]
    steps = seconds / dt_s
    report.out(f"sim time per row: {seconds:.1f} s = {steps:.0f} steps of {dt_s * 1e3:.1f} ms\n")
    header = (
        f"{'loop':38s} {'us/step':>8s} {'RTF max':>8s} {'x base':>7s} {'p99 tick ms':>12s}  note"
    )
    report.out(header)
    report.out("-" * len(header))
    for label, wall, p99, note in rows:
        report.out(
            f"{label:38s} {wall / steps * 1e6:8.1f} {seconds / wall:8.1f} "
            f"{wall / base_wall:7.1f} {p99 * 1e3:12.3f}  {note}"
        )
        report.figure(f"rtf[{label}]", seconds / wall)
    report.target("worst RTF (unpaced)", min(seconds / r[1] for r in rows), ">=", 1.0)
    report.target("worst p99 tick", max(r[2] for r in rows) * 1e3, "<", 5.0, "ms", "200 Hz")
    report.target("task circle error", report.figures["task_circle_error_mm"], "<=", 2.0, "mm")
    report.target("max |qd| / Franka limit", c.max_velocity_ratio, "<=", 1.0, "", "issue 11")
    report.target("position violations", c.position_violations, "==", 0)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
